"""``TilingOptions``: the one declaration of the tiling stage's options, validated up front."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from .assign import ASSIGN_METHODS
from .errors import TilingConfigError

#: LAS classes used when ``classes`` is left to auto-detection (ASPRS: 6 = building).
AUTO_BUILDING_CLASSES = (6,)
#: ``ground_model``: auto = the ring around each footprint where the cloud has ground classes, else
#: a CSF terrain model; ring = always the ring (ground-class median or low percentile); csf = the
#: cloth simulation filter's terrain model; classes = a terrain model from the ground classes.
GROUND_MODELS = ("auto", "ring", "csf", "classes")


@dataclass(frozen=True)
class TilingOptions:
    """Options of the tiling stage; invalid values raise ``TilingConfigError`` at construction.

    ``classes``: ``None`` = auto (keep class 6 when the cloud has class-6 points, otherwise fall
    back to the height rule used for unclassified SfM clouds); ``()`` = ignore classification and
    always use the height rule; ``(6, ...)`` = keep exactly these classes.
    """

    buffer_m: float = 0.0  # points this far outside the footprint still belong to it
    classes: tuple[int, ...] | None = None  # building classes (see above)
    ground_classes: tuple[int, ...] = (2,)  # LAS classes that are ground
    tile_size_m: float = 250.0  # grid cell size: the unit of locality and parallel work
    chunk_size: int = 1_000_000  # points read per chunk (bounds the reader's memory)
    group_points: int = 2_000_000  # points held at once (estimated): footprints go in groups of tiles; 0 = one group
    min_points: int = 1  # buildings with fewer selected points are reported, not emitted
    points_crs: str | None = None  # supplies/overrides the points' CRS, e.g. "EPSG:28992"
    footprints_crs: str | None = None  # supplies/overrides the footprints' CRS
    require_crs: bool = True  # without any CRS for the points: error (True) or assume footprints'
    id_field: str | None = None  # footprint id attribute; None = auto (see footprints.py)
    layer: str | None = None  # footprint layer name for multi-layer files
    ground_ring_m: float = 3.0  # width of the ring around a footprint used for the ground height
    ground_percentile: float = 5.0  # percentile for ground without ground classes (SfM)
    min_ground_points: int = 3  # ground-class points needed in the ring for the median method
    min_height_above_ground_m: float = 1.0  # height rule: keep points this far above ground
    nonfinite: str = "drop"  # NaN/inf coordinates: "drop" (counted) or "error"
    multipolygon: str = "largest"  # "largest" part kept, or "split" into one footprint per part
    multipolygon_merge_m: float = 0.05  # parts of a footprint closer than this are first merged into one
    min_area_m2: float = 1.0  # smaller footprints are rejected ("too_small")
    ground_model: str = "auto"  # "auto" | "ring" | "csf" | "classes" (see ground.py / raster.py)
    vegetation: bool = True  # height rule: drop points over cells the ground model calls vegetation
    raster_cell_m: float = 1.0  # cell of the cloud raster behind the ground model
    assign: str = "raster"  # point-in-footprint: "raster" (lookup + exact tests at edges) | "exact" (plain)

    def __post_init__(self) -> None:
        _positive("tile_size_m", self.tile_size_m)
        _non_negative("buffer_m", self.buffer_m)
        _non_negative("ground_ring_m", self.ground_ring_m)
        _non_negative("min_height_above_ground_m", self.min_height_above_ground_m)
        _non_negative("min_area_m2", self.min_area_m2)
        _non_negative("multipolygon_merge_m", self.multipolygon_merge_m)
        if not (0.0 <= self.ground_percentile <= 100.0):
            raise TilingConfigError(f"tiling: ground_percentile must be in [0, 100], got {self.ground_percentile}")
        for name in ("chunk_size",):
            if int(getattr(self, name)) < 1:
                raise TilingConfigError(f"tiling: {name} must be >= 1, got {getattr(self, name)}")
        for name in ("min_points", "min_ground_points", "group_points"):
            if int(getattr(self, name)) < 0:
                raise TilingConfigError(f"tiling: {name} must be >= 0, got {getattr(self, name)}")
        _positive("raster_cell_m", self.raster_cell_m)
        if self.ground_model not in GROUND_MODELS:
            raise TilingConfigError(f"tiling: ground_model must be one of {', '.join(GROUND_MODELS)}, "
                                    f"got {self.ground_model!r}")
        if self.assign not in ASSIGN_METHODS:
            raise TilingConfigError(f"tiling: assign must be one of {', '.join(ASSIGN_METHODS)}, got {self.assign!r}")
        if self.nonfinite not in ("drop", "error"):
            raise TilingConfigError(f"tiling: nonfinite must be 'drop' or 'error', got {self.nonfinite!r}")
        if self.multipolygon not in ("largest", "split"):
            raise TilingConfigError(f"tiling: multipolygon must be 'largest' or 'split', got {self.multipolygon!r}")
        for name in ("classes", "ground_classes"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, (str, bytes)) or not all(isinstance(c, int) and 0 <= c <= 255 for c in value):
                raise TilingConfigError(f"tiling: {name} must be LAS class numbers 0-255, got {value!r}")
            object.__setattr__(self, name, tuple(int(c) for c in value))
        from .crs import parse_crs  # validates the spelling before any data is read

        for name in ("points_crs", "footprints_crs"):
            if getattr(self, name) is not None:
                parse_crs(getattr(self, name), option=name)

    def replace(self, **changes) -> "TilingOptions":
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise TilingConfigError(f"tiling: unknown option(s) {unknown}; known: {sorted(known)}")
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return TilingOptions(**values)


def _positive(name: str, v: float) -> None:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
        raise TilingConfigError(f"tiling: {name} must be a positive number, got {v!r}")


def _non_negative(name: str, v: float) -> None:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise TilingConfigError(f"tiling: {name} must be a finite number >= 0, got {v!r}")
