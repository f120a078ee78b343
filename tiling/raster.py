"""A coarse raster of the whole cloud, filled while the points stream, and what is derived from it.

``CloudRaster`` keeps per cell (``cell_m``, 1 m by default): the point count, the lowest and the
highest z, the lowest z of the ground-class points, the count of building-class points, of
points that are not the last of several returns (LiDAR penetrating vegetation) and the summed
excess green of coloured points. Memory is the raster's, never the cloud's (a 1 km x 1 km area at
1 m: about 50 MB).

From it:

- ``ground_model``: a DTM (terrain height per cell). From the ground classes where the cloud has
  them; otherwise the cloth simulation filter (CSF, Zhang et al. 2016; PyPI
  ``cloth-simulation-filter``) run on the lowest point of every cell, which keeps CSF fast on any
  cloud size, the ground cells then interpolated linearly (nearest beyond their hull).
- ``vegetation_mask``: cells above the ground holding many non-last returns (LiDAR), or, in a
  cloud without return numbers, green ones (photogrammetry's colours); clouds with neither get
  none (see the function).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

MAX_CELLS = 40_000_000  # a larger extent gets coarser cells (recorded in ``cell_m``)
VEG_MULTI_RETURN_SHARE = 0.25  # share of non-last returns above which a cell is vegetation
VEG_EXCESS_GREEN = 0.1  # mean excess green 2g - r - b (chromatic) above which a cell is vegetation
CSF_CLOTH_RESOLUTION_M = 1.0
CSF_RIGIDNESS = 3  # 1 steep terrain .. 3 flat (cities)
CSF_CLASS_THRESHOLD_M = 0.5


@dataclass
class CloudRaster:
    x0: float
    y0: float
    cell_m: float
    nx: int
    ny: int

    def __post_init__(self) -> None:
        shape = (self.ny, self.nx)
        self.count = np.zeros(shape, np.int32)
        self.zmin = np.full(shape, np.inf)
        self.zmax = np.full(shape, -np.inf)
        self.zmin_ground = np.full(shape, np.inf)
        self.n_building = np.zeros(shape, np.int32)
        self.n_ground = np.zeros(shape, np.int32)
        self.n_not_last = np.zeros(shape, np.int32)
        self.exg_sum = np.zeros(shape, np.float64)  # excess green of the points' chromatic coordinates
        self.n_rgb = np.zeros(shape, np.int32)
        self.classified = False
        self.has_returns = False
        self.has_rgb = False

    @classmethod
    def covering(cls, bounds, cell_m: float = 1.0, margin_m: float = 2.0) -> "CloudRaster":
        minx, miny, maxx, maxy = bounds
        w, h = maxx - minx + 2 * margin_m, maxy - miny + 2 * margin_m
        cell = max(cell_m, math.sqrt(w * h / MAX_CELLS))
        if cell > cell_m:
            log.warning("cloud raster: %.0f x %.0f m at %.2f m cells would exceed %d cells; using %.2f m cells",
                        w, h, cell_m, MAX_CELLS, cell)
        return cls(minx - margin_m, miny - margin_m, cell, int(math.ceil(w / cell)) + 1, int(math.ceil(h / cell)) + 1)

    def index(self, x, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, column, inside) of coordinates; outside ones are clipped and flagged."""
        ix = np.floor((np.asarray(x) - self.x0) / self.cell_m).astype(np.int64)
        iy = np.floor((np.asarray(y) - self.y0) / self.cell_m).astype(np.int64)
        inside = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        return np.clip(iy, 0, self.ny - 1), np.clip(ix, 0, self.nx - 1), inside

    def add(self, chunk, building_classes: tuple[int, ...], ground_classes: tuple[int, ...]) -> None:
        if len(chunk) == 0:
            return
        r, c, inside = self.index(chunk.x, chunk.y)
        r, c, z = r[inside], c[inside], chunk.z[inside]
        flat = r * self.nx + c
        np.add.at(self.count.reshape(-1), flat, 1)
        np.minimum.at(self.zmin.reshape(-1), flat, z)
        np.maximum.at(self.zmax.reshape(-1), flat, z)
        if chunk.classification is not None:
            cls = chunk.classification[inside]
            if cls.size and cls.max() > 1:  # classes 0/1 only: created or "never classified"
                self.classified = True
            g = np.isin(cls, ground_classes)
            np.add.at(self.n_ground.reshape(-1), flat[g], 1)
            np.minimum.at(self.zmin_ground.reshape(-1), flat[g], z[g])
            np.add.at(self.n_building.reshape(-1), flat[np.isin(cls, building_classes)], 1)
        if chunk.return_number is not None and chunk.number_of_returns is not None:
            rn, nr = chunk.return_number[inside], chunk.number_of_returns[inside]
            if nr.size and nr.max() > 1:
                self.has_returns = True
            np.add.at(self.n_not_last.reshape(-1), flat[rn < nr], 1)
        if chunk.rgb is not None:
            rgb = np.asarray(chunk.rgb, dtype=np.float64)[inside]
            total = rgb.sum(axis=1)
            lit = total > 0  # black points (no colour assigned) say nothing
            if lit.any():
                self.has_rgb = True
                red, green, blue = (rgb[lit, k] / total[lit] for k in range(3))
                np.add.at(self.exg_sum.reshape(-1), flat[lit], 2 * green - red - blue)
                np.add.at(self.n_rgb.reshape(-1), flat[lit], 1)

    def centres(self, rows, cols) -> tuple[np.ndarray, np.ndarray]:
        return self.x0 + (cols + 0.5) * self.cell_m, self.y0 + (rows + 0.5) * self.cell_m

    def sample(self, grid: np.ndarray, x, y) -> np.ndarray:
        r, c, _ = self.index(x, y)
        return grid[r, c]


@dataclass(frozen=True)
class GroundModel:
    """A DTM on the raster's grid and how it was made (``method``: ``ground_classes`` or ``csf``)."""

    raster: CloudRaster
    dtm: np.ndarray  # (ny, nx) terrain z per cell, finite everywhere
    method: str
    n_ground_cells: int
    vegetation: np.ndarray  # (ny, nx) bool
    vegetation_cue: str = "returns"  # "returns", "colour" (no return numbers, but RGB), or "none"

    def height(self, x, y) -> np.ndarray:
        """Height of points above the terrain."""
        return np.asarray(self.raster.sample(self.dtm, x, y))

    def is_vegetation(self, x, y) -> np.ndarray:
        r, c, inside = self.raster.index(x, y)
        return self.vegetation[r, c] & inside


def ground_model(raster: CloudRaster, method: str = "auto", min_ground_cells: int = 10,
                 min_height_m: float = 1.0) -> GroundModel | None:
    """The DTM: ``method`` ``classes``, ``csf`` or ``auto`` (classes where at least
    ``min_ground_cells`` cells hold ground-class points, else CSF). None for an empty raster."""
    occupied = raster.count > 0
    if not occupied.any():
        return None
    ground = raster.n_ground > 0
    if method == "classes" or (method == "auto" and raster.classified and ground.sum() >= min_ground_cells):
        zg, used = np.where(ground, raster.zmin_ground, np.nan), "ground_classes"
    else:
        zg, used = _csf_ground(raster), "csf"
    n = int(np.isfinite(zg).sum())
    if n == 0:
        return None
    dtm = _fill(raster, zg)
    veg = vegetation_mask(raster, dtm, min_height_m)
    cue = "returns" if raster.has_returns else "colour" if raster.has_rgb else "none"
    return GroundModel(raster, dtm, used, n, veg, cue)


def _csf_ground(raster: CloudRaster) -> np.ndarray:
    """Ground z per cell (NaN elsewhere): CSF on the lowest point of each occupied cell."""
    import CSF

    rows, cols = np.nonzero(raster.count > 0)
    x, y = raster.centres(rows, cols)
    z = raster.zmin[rows, cols]
    csf = CSF.CSF()
    csf.params.bSloopSmooth = True
    csf.params.cloth_resolution = max(CSF_CLOTH_RESOLUTION_M, raster.cell_m)
    csf.params.rigidness = CSF_RIGIDNESS
    csf.params.class_threshold = CSF_CLASS_THRESHOLD_M
    csf.params.interations = 500
    csf.params.time_step = 0.65
    # CSF works in local coordinates best (float precision): shift to the raster's origin
    csf.setPointCloud(np.column_stack([x - raster.x0, y - raster.y0, z]).astype(np.float64))
    g, ng = CSF.VecInt(), CSF.VecInt()
    with _quiet_stdout():  # CSF prints its progress on the C stdout
        csf.do_filtering(g, ng, False)
    idx = np.asarray(list(g), dtype=np.int64)
    out = np.full(raster.count.shape, np.nan)
    out[rows[idx], cols[idx]] = z[idx]
    return out


class _quiet_stdout:
    """Silence file descriptor 1 (C++ progress output) for the duration of a block."""

    def __enter__(self):
        import os
        import sys

        sys.stdout.flush()
        self._saved = os.dup(1)
        self._null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(self._null, 1)

    def __exit__(self, *exc):
        import os

        os.dup2(self._saved, 1)
        os.close(self._saved)
        os.close(self._null)
        return False


def _fill(raster: CloudRaster, zg: np.ndarray) -> np.ndarray:
    """Ground cells spread over the gaps (buildings, water, trees) by normalised convolution at
    growing window sizes (the mean of the known cells nearby), nearest cell beyond."""
    from scipy.ndimage import distance_transform_edt, uniform_filter

    known = np.isfinite(zg)
    out = np.where(known, zg, np.nan)
    w, v = known.astype(float), np.where(known, zg, 0.0)
    size = 3
    while (~np.isfinite(out)).any() and size <= 2 * max(out.shape) + 1:
        num, den = uniform_filter(v, size, mode="constant"), uniform_filter(w, size, mode="constant")
        gap = ~np.isfinite(out) & (den > 1e-9)
        out[gap] = num[gap] / den[gap]
        size = 2 * size - 1
    missing = ~np.isfinite(out)
    if missing.any():
        _, (ir, ic) = distance_transform_edt(missing, return_indices=True)
        out = out[ir, ic]
    return out


def vegetation_mask(raster: CloudRaster, dtm: np.ndarray, min_height_m: float) -> np.ndarray:
    """Cells above the ground that are vegetation, from LiDAR's several returns per pulse: the
    share of non-last returns (the beam went through leaves), median-filtered over 3 x 3 cells,
    above ``VEG_MULTI_RETURN_SHARE``. On Delft (AHN3) this flags 88 % of the tree cells and 1.7 %
    of the building cells.

    Without return numbers but with colour (photogrammetry, coloured scans), the cue is the
    colour: the cell's mean excess green ``2g - r - b`` of the points' chromatic coordinates
    (``r = R / (R + G + B)``..., so 8- and 16-bit colours read alike), median-filtered over 3 x 3
    cells, above ``VEG_EXCESS_GREEN``: leaves are green, roofs grey, red, brown or black; a roof
    covered in green (sedum) is taken for vegetation too. Without either nothing is flagged: the
    surface's roughness (the RMS residual of a plane fitted over 3 x 3 cells) was tried and does not
    separate trees from roofs (on Delft and on the demo city with its returns removed it flagged
    more roof than tree at every threshold from 0.4 to 2 m), so it is not used.
    """
    from scipy.ndimage import median_filter

    if raster.has_returns:
        share = raster.n_not_last / np.maximum(raster.count, 1)
        veg = median_filter(share, size=3) > VEG_MULTI_RETURN_SHARE
    elif raster.has_rgb:
        exg = np.where(raster.n_rgb > 0, raster.exg_sum / np.maximum(raster.n_rgb, 1), 0.0)
        veg = median_filter(exg, size=3) > VEG_EXCESS_GREEN
    else:
        return np.zeros(raster.count.shape, bool)
    occupied = raster.count > 0
    dsm = np.where(occupied, raster.zmax, -np.inf)
    veg &= occupied & (dsm - dtm > min_height_m)
    if raster.classified:
        veg &= raster.n_building == 0  # a classified building cell is never vegetation
    return veg
