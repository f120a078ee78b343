"""Geometry refinement of decoded programs (snapping, geometry-preserving simplification)."""
from .simplify import merge_redundant_layers
from .snap import snap_point, snap_program

__all__ = ["merge_redundant_layers", "snap_point", "snap_program"]
