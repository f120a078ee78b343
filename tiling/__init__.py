"""Tiling: point clouds + footprints -> one ``BuildingTile`` per building.

Readers for LAS/LAZ (streamed), PLY/PCD/XYZ and footprint files, CRS handling, streamed
point-to-footprint assignment on a tile grid, and ground estimation. See docs/tiling.md.
"""
from .errors import (CRSMismatchError, CRSUnitError, FootprintFileError, GeographicCRSError, InputError,
                     MissingCRSError, NoOverlapError, NonFiniteCoordinatesError, PointFileError, TilingConfigError,
                     TilingError)
from .footprints import FootprintSet, read_footprints
from .options import TilingOptions
from .plan import FileStats, FootprintStats, TilingPlan, TilingSummary, iter_building_tiles, tile_buildings, tile_key
from .points import open_point_source
from .types import BuildingTile, Footprint, GroundEstimate, PointChunk, RejectedFootprint, TileStats

__all__ = [
    "BuildingTile", "CRSMismatchError", "CRSUnitError", "FileStats", "Footprint", "FootprintFileError",
    "FootprintSet", "GeographicCRSError",
    "FootprintStats", "GroundEstimate", "InputError", "MissingCRSError", "NoOverlapError",
    "NonFiniteCoordinatesError", "PointChunk", "PointFileError", "RejectedFootprint", "TileStats",
    "TilingConfigError", "TilingError", "TilingOptions", "TilingPlan", "TilingSummary",
    "iter_building_tiles", "open_point_source", "read_footprints", "tile_buildings", "tile_key",
]
