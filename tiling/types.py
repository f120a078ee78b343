"""Value types of the tiling stage (frozen dataclasses; coordinates and units named explicitly).

Coordinates stay float64 in CRS units until a ``BuildingTile`` is made; the tile then holds
float32 metres relative to a float64 ``origin`` that always travels with it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import shapely

#: How the ground height of a building was estimated (``GroundEstimate.method``).
GROUND_CLASS_RING_MEDIAN = "ground_class_ring_median"  # median z of ground-class points in the ring
RING_PERCENTILE = "ring_percentile"  # low percentile of all points in/around the footprint
# "dtm_csf" / "dtm_ground_classes": median of a terrain model along the ring (ground.estimate_ground_dtm)
INSIDE_PERCENTILE = "inside_percentile"  # low percentile of the building's own points (no ring)
NO_GROUND = "none"  # no points at all near the footprint


@dataclass(frozen=True, eq=False)
class PointChunk:
    """A block of points read from one file: float64 x/y/z in the cloud's CRS units.

    ``offset`` is the index of the chunk's first point in its file (before dropping non-finite
    points), so a chunk can be traced back to the file in error messages and tests.
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    classification: np.ndarray | None  # uint8 LAS class per point, None for unclassified formats
    crs: str | None
    source: str
    offset: int = 0
    intensity: np.ndarray | None = None
    return_number: np.ndarray | None = None
    number_of_returns: np.ndarray | None = None
    rgb: np.ndarray | None = None  # (N, 3) colour in the file's own scale (8 or 16 bit), None without colour
    n_nonfinite_dropped: int = 0

    def __len__(self) -> int:
        return int(self.x.shape[0])

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(minx, miny, maxx, maxy) of the chunk; raises on an empty chunk."""
        return (float(self.x.min()), float(self.y.min()), float(self.x.max()), float(self.y.max()))


@dataclass(frozen=True)
class Footprint:
    """One building outline: a valid shapely Polygon in ``crs`` (possibly with holes).

    ``repairs`` lists what was done to make the input polygon usable (``make_valid``, kept the
    largest of several parts, reprojected ...), one human-readable line each.
    """

    id: str
    polygon: shapely.Polygon
    crs: str | None
    index: int  # feature index in the footprint file (0-based), the run's footprint order
    repairs: tuple[str, ...] = ()
    attributes: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False)

    @property
    def area_m2(self) -> float:
        return float(self.polygon.area)

    @property
    def anchor_xy(self) -> tuple[float, float]:
        """A point guaranteed inside the polygon: decides the footprint's grid tile."""
        p = self.polygon.representative_point()
        return (float(p.x), float(p.y))


@dataclass(frozen=True)
class RejectedFootprint:
    """A feature that could not be turned into a usable footprint, with a reason code."""

    id: str
    index: int
    reason: str  # e.g. "empty_geometry", "not_polygonal", "too_small", "invalid_unrepairable"
    message: str


@dataclass(frozen=True)
class GroundEstimate:
    """Ground height of one building in CRS z units and how it was obtained."""

    z: float
    method: str
    n_points: int


@dataclass(frozen=True)
class TileStats:
    """Per-building statistics, computed on the points handed to the model."""

    n_points: int
    class_counts: tuple[tuple[int, int], ...]  # (LAS class, count), ascending class
    density_per_m2: float  # n_points / footprint area
    n_candidates: int  # points inside the (buffered) footprint before the class/height selection
    n_files: int  # how many point files contributed (> 1 for buildings across file borders)
    extent: str  # "inside" | "partial" | "outside": footprint versus the cloud's extent
    selection: str  # how points were selected, e.g. "classes=6" or "height>1.0m"
    z_min: float
    z_max: float
    note: str | None = None  # set when the points were selected by a fallback rule (ground.py)

    def class_count(self, cls: int) -> int:
        return dict(self.class_counts).get(cls, 0)


@dataclass(frozen=True, eq=False)
class BuildingTile:
    """Everything the model pass needs for one building.

    ``xyz_local`` are float32 metres relative to ``origin`` (float64: the footprint anchor in x/y,
    the ground estimate in z), so ``z`` in the local frame is height above the estimated ground.
    """

    footprint: Footprint
    tile: tuple[int, int]
    origin: np.ndarray  # (3,) float64, CRS units
    xyz_local: np.ndarray  # (N, 3) float32 metres
    classification: np.ndarray | None  # (N,) uint8 or None
    ground: GroundEstimate
    stats: TileStats
    crs: str | None

    @property
    def id(self) -> str:
        return self.footprint.id

    @property
    def ground_z(self) -> float:
        return self.ground.z

    @property
    def n_points(self) -> int:
        return int(self.xyz_local.shape[0])

    def xyz_world(self) -> np.ndarray:
        """(N, 3) float64 coordinates back in the CRS."""
        return self.xyz_local.astype(np.float64) + self.origin
