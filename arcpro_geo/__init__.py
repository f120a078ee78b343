"""arcpro-geo: city point clouds to LOD2 building models through architectural programs."""
__version__ = "0.1.0"
