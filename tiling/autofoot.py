"""Footprints derived from the cloud (``--footprints auto``), for cities without a footprint file.

1. One streaming pass fills a ``CloudRaster`` (cells of ``cell_m``, 0.5 m by default).
2. Building cells: those holding building-class points where the cloud has them; otherwise cells
   whose highest point stands more than ``min_height_m`` above the terrain model (CSF) and that
   the model does not call vegetation.
3. Closing (fills the gaps between scan lines), holes below ``min_hole_m2`` filled, and the mask
   cut where the roof height jumps by more than ``split_jump_m`` between neighbouring cells (a
   taller neighbour in a row of houses); connected regions are buildings, those smaller than
   ``min_area_m2`` are dropped, cut cells go to the nearest region.
4. Each region's outline (union of its cells) is regularised: the dominant direction is the
   length-weighted mode of the simplified outline's edge directions (modulo 90 degrees); edges
   within ``snap_deg`` of it or of its perpendicular are made exactly parallel to it (so corners
   become right angles where the building has them), other edges keep their own direction;
   neighbouring vertices are the intersections of consecutive edge lines. A regularised outline
   that is invalid or moves too far from the cells' outline (IoU below 0.85) is replaced by the
   simplified one.

The result is written as a GeoPackage (layer ``footprints``, ids ``auto-00001``..., the method and
cell counts as attributes) and then read like any footprint file.
"""
from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass

import numpy as np
import shapely

from .crs import crs_name, horizontal
from .errors import MissingCRSError, PointFileError
from .options import AUTO_BUILDING_CLASSES, TilingOptions
from .points import open_point_source, resolve_points_crs
from .raster import CloudRaster, ground_model

log = logging.getLogger(__name__)

AUTO_LAYER = "footprints"


@dataclass(frozen=True)
class AutoFootprintOptions:
    cell_m: float = 0.5
    min_height_m: float = 2.5  # building cells without classes: this far above the terrain
    min_area_m2: float = 12.0
    min_hole_m2: float = 25.0
    split_jump_m: float = 2.0
    snap_deg: float = 15.0
    simplify_m: float | None = None  # default: 1.5 cells


@dataclass(frozen=True)
class AutoFootprints:
    path: str
    n: int
    method: str  # "classes=6" or "csf height>2.5m, vegetation removed"
    crs: str | None
    cell_m: float


def derive_footprints(point_paths, out_path, options: TilingOptions | None = None,
                      auto: AutoFootprintOptions | None = None) -> AutoFootprints:
    """Derive footprints from the clouds and write them to ``out_path`` (GeoPackage)."""
    import geopandas

    options, auto = options or TilingOptions(), auto or AutoFootprintOptions()
    sources = [open_point_source(os.fspath(p), options.nonfinite) for p in point_paths]
    crs = resolve_points_crs(sources, options.points_crs)
    if crs is None and options.require_crs:
        raise MissingCRSError(f"{sources[0].path} has no CRS record and no points CRS was given; --footprints auto "
                              "needs it to write the footprints: pass --points-crs EPSG:xxxx", sources[0].path)
    boxes = [s.info.bounds for s in sources if s.info.bounds is not None]
    if not boxes:
        raise PointFileError(f"the point files hold no points ({', '.join(s.path for s in sources)})", sources[0].path)
    bounds = (min(b[0] for b in boxes), min(b[1] for b in boxes), max(b[2] for b in boxes), max(b[3] for b in boxes))
    raster = CloudRaster.covering(bounds, auto.cell_m)
    building_classes = options.classes or AUTO_BUILDING_CLASSES
    for s in sources:
        for chunk in s.iter_chunks(options.chunk_size, crs_name(crs)):
            raster.add(chunk, building_classes, options.ground_classes)
    polys, method = footprints_from_raster(raster, building_classes, options, auto)
    ids = [f"auto-{k:05d}" for k in range(1, len(polys) + 1)]
    gdf = geopandas.GeoDataFrame({"id": ids, "source": ["arcpro auto footprints"] * len(polys),
                                  "method": [method] * len(polys),
                                  "area_m2": [round(float(p.area), 2) for p in polys]},
                                 geometry=list(polys), crs=None if crs is None else horizontal(crs))
    tmp = os.fspath(out_path) + ".tmp.gpkg"
    if os.path.exists(tmp):
        os.remove(tmp)
    gdf.to_file(tmp, layer=AUTO_LAYER, driver="GPKG")
    os.replace(tmp, out_path)
    log.info("derived %d footprints from the cloud (%s) -> %s", len(polys), method, out_path)
    return AutoFootprints(os.fspath(out_path), len(polys), method, crs_name(crs), raster.cell_m)


def footprints_from_raster(raster: CloudRaster, building_classes, options: TilingOptions,
                           auto: AutoFootprintOptions) -> tuple[list, str]:
    from scipy import ndimage

    cell = raster.cell_m
    occupied = raster.count > 0
    if raster.classified and (raster.n_building > 0).any():
        mask = raster.n_building > 0
        method = "classes=" + ",".join(map(str, building_classes))
        dsm_ok = mask
    else:
        gm = ground_model(raster, "csf" if options.ground_model in ("auto", "ring") else options.ground_model,
                          min_height_m=auto.min_height_m)
        if gm is None:
            return [], "no terrain model"
        dsm = np.where(occupied, raster.zmax, -np.inf)
        mask = (dsm - gm.dtm > auto.min_height_m)
        if options.vegetation:
            mask &= ~gm.vegetation
        veg = ""
        if options.vegetation:
            veg = (f", vegetation removed by {gm.vegetation_cue}" if gm.vegetation_cue != "none"
                   else ", vegetation kept: no return numbers nor colours")
        method = f"{gm.method} height>{auto.min_height_m:g}m{veg}"
        dsm_ok = mask
    k = max(1, int(round(1.0 / cell)))  # about 1 m
    mask = ndimage.binary_closing(mask, np.ones((k + 1, k + 1), bool))
    mask = ndimage.binary_opening(mask, np.ones((k, k), bool))  # thin bridges and lone cells
    mask = _fill_small_holes(mask, auto.min_hole_m2 / cell ** 2)
    labels = _split_by_height(mask, np.where(dsm_ok | mask, raster.zmax, np.nan), auto, cell)
    out = []
    for lab in range(1, int(labels.max()) + 1):
        region = labels == lab
        if region.sum() * cell * cell < auto.min_area_m2:
            continue
        poly = _cells_polygon(raster, region)
        if poly is None or poly.area < auto.min_area_m2:
            continue
        out.append(regularise(poly, cell, auto))
    out = [p for p in out if p is not None and not p.is_empty and p.area >= auto.min_area_m2]
    # a deterministic order: west to east, then south to north, by representative point
    out.sort(key=lambda p: (round(p.representative_point().x, 1), round(p.representative_point().y, 1)))
    return out, method


def _fill_small_holes(mask: np.ndarray, max_cells: float) -> np.ndarray:
    from scipy import ndimage

    holes, n = ndimage.label(~mask)
    if n == 0:
        return mask
    sizes = np.bincount(holes.ravel())
    border = np.unique(np.concatenate([holes[0], holes[-1], holes[:, 0], holes[:, -1]]))
    small = sizes <= max_cells
    small[0] = False
    small[border] = False
    return mask | small[holes]


def _split_by_height(mask: np.ndarray, dsm: np.ndarray, auto: AutoFootprintOptions, cell: float) -> np.ndarray:
    """Connected building regions, cut where neighbouring cells' roofs differ by > split_jump_m."""
    from scipy import ndimage

    z = np.where(mask & np.isfinite(dsm), dsm, np.nan)
    z = ndimage.median_filter(np.nan_to_num(z, nan=-1e9), size=3)
    z = np.where(mask, z, np.nan)
    jump = np.zeros(mask.shape, bool)
    for axis in (0, 1):
        d = np.abs(np.diff(z, axis=axis))
        cut = np.nan_to_num(d, nan=0.0) > auto.split_jump_m
        if axis == 0:
            jump[:-1] |= cut
            jump[1:] |= cut
        else:
            jump[:, :-1] |= cut
            jump[:, 1:] |= cut
    core = mask & ~jump
    labels, n = ndimage.label(core)
    if n == 0:
        return labels
    sizes = np.bincount(labels.ravel()) * cell * cell
    small = sizes < auto.min_area_m2 / 2
    small[0] = False
    labels[small[labels]] = 0
    # every masked cell goes to the nearest kept region (cut cells, small pieces)
    _, (ir, ic) = ndimage.distance_transform_edt(labels == 0, return_indices=True)
    nearest = labels[ir, ic]
    return np.where(mask, nearest, 0)


def _cells_polygon(raster: CloudRaster, region: np.ndarray):
    """The union of a region's cells as a polygon (row runs merged into boxes first)."""
    rows, = np.nonzero(region.any(axis=1))
    boxes = []
    for r in rows:
        line = np.concatenate([[False], region[r], [False]])
        d = np.diff(line.astype(np.int8))
        starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
        y0 = raster.y0 + r * raster.cell_m
        for a, b in zip(starts, ends):
            boxes.append(shapely.box(raster.x0 + a * raster.cell_m, y0, raster.x0 + b * raster.cell_m,
                                     y0 + raster.cell_m))
    if not boxes:
        return None
    u = shapely.union_all(boxes)
    if isinstance(u, shapely.MultiPolygon):
        u = max(u.geoms, key=lambda g: g.area)
    return u if isinstance(u, shapely.Polygon) else None


def dominant_direction(poly) -> float:
    """The length-weighted mode of the outline's edge directions modulo 90 degrees (radians)."""
    xy = np.asarray(poly.exterior.coords)
    d = np.diff(xy, axis=0)
    length = np.hypot(d[:, 0], d[:, 1])
    ang = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 90.0
    hist = np.zeros(90)
    np.add.at(hist, np.floor(ang).astype(int) % 90, length)
    kernel = np.exp(-0.5 * (np.arange(-5, 6) / 2.0) ** 2)
    smooth = np.array([sum(hist[(i + k) % 90] * w for k, w in zip(range(-5, 6), kernel)) for i in range(90)])
    peak = int(np.argmax(smooth))
    # refine: circular mean (period 90) of the edges within 10 degrees of the peak
    diff = (ang - peak + 45.0) % 90.0 - 45.0
    near = np.abs(diff) <= 10.0
    if near.any():
        return math.radians(peak + float(np.average(diff[near], weights=length[near] ** 2)))
    return math.radians(peak)


def regularise(poly, cell: float, auto: AutoFootprintOptions):
    """Right angles where they are: the simplified outline's edges near the dominant direction or
    its normal made exactly parallel to it, others kept, consecutive edge lines intersected;
    failing that (invalid, or IoU with the cells' outline below 0.85), the simplified outline."""
    tol = auto.simplify_m if auto.simplify_m is not None else 1.5 * cell
    holes = [h for h in poly.interiors if shapely.Polygon(h).area >= auto.min_hole_m2]
    poly = shapely.Polygon(poly.exterior, holes)
    base = poly.simplify(tol, preserve_topology=True)
    if not isinstance(base, shapely.Polygon) or base.is_empty:
        return None
    theta = dominant_direction(base)
    c = base.centroid
    iou = lambda a: shapely.area(shapely.intersection(a, poly)) / max(shapely.area(shapely.union(a, poly)), 1e-9)
    rot = shapely.affinity.rotate(base, -theta, origin=c, use_radians=True)
    ext = _snap_ring(np.asarray(rot.exterior.coords)[:-1], cell, auto)
    ints = [r for r in (_snap_ring(np.asarray(h.coords)[:-1], cell, auto) for h in rot.interiors) if r is not None]
    if ext is None:
        return shapely.orient_polygons(base)
    cand = shapely.Polygon(ext, [r for r in ints if shapely.Polygon(r).is_valid])
    cand = shapely.affinity.rotate(cand, theta, origin=c, use_radians=True)
    if not cand.is_valid:
        cand = shapely.make_valid(cand)
        if isinstance(cand, shapely.MultiPolygon):
            cand = max(cand.geoms, key=lambda g: g.area)
    if not isinstance(cand, shapely.Polygon) or cand.is_empty or iou(cand) < 0.85:
        return shapely.orient_polygons(base)
    return shapely.orient_polygons(cand.simplify(0.01))


def _snap_ring(xy: np.ndarray, cell: float, auto: AutoFootprintOptions):
    """Vertices of a ring (axis-aligned frame) with near-axis edges made exactly axis-parallel."""
    n = len(xy)
    if n < 3:
        return None
    snap = math.radians(auto.snap_deg)
    edges = []  # (kind, point, direction, length); kind "h", "v" or "o"
    for i in range(n):
        a, b = xy[i], xy[(i + 1) % n]
        d = b - a
        length = float(np.hypot(*d))
        if length < 1e-9:
            continue
        ang = math.atan2(d[1], d[0])
        m = (ang + math.pi / 4) % (math.pi / 2) - math.pi / 4  # deviation from the nearest axis
        horizontal_edge = abs(math.sin(ang)) < abs(math.cos(ang))
        if abs(m) <= snap:
            mid = (a + b) / 2
            edges.append(("h", np.array([0.0, mid[1]]), np.array([1.0, 0.0]), length, a) if horizontal_edge else
                         ("v", np.array([mid[0], 0.0]), np.array([0.0, 1.0]), length, a))
        else:
            edges.append(("o", a.astype(float), d / length, length, a))
    # short edges off both directions are left-overs of the cells' staircase at a corner or a
    # step: dropped, so that their neighbours meet (a real oblique wall is longer than that)
    short = max(4.0, 8.0 * cell)
    if sum(e[0] != "o" for e in edges) >= 3:
        edges = [e for e in edges if e[0] != "o" or e[3] >= short]
    # merge consecutive parallel snapped edges that lie (almost) on one line (offsets within a
    # metre: a smaller step is the cells' noise, not the building's)
    merge_m = max(1.0, 2.0 * cell)

    def joined(p, e):
        """``p`` and ``e`` as one edge, or None when they are not parallel neighbours on one line."""
        if e[0] == "o" or p[0] != e[0]:
            return None
        axis = 1 if e[0] == "h" else 0
        if abs(p[1][axis] - e[1][axis]) >= merge_m:
            return None
        w = p[3] + e[3]
        pt = p[1].copy()
        pt[axis] = (p[1][axis] * p[3] + e[1][axis] * e[3]) / w
        return (e[0], pt, e[2], w, p[4])

    merged = []
    for e in edges:
        j = joined(merged[-1], e) if merged else None
        if j is not None:
            merged[-1] = j
        else:
            merged.append(e)
    if len(merged) > 1 and (j := joined(merged[-1], merged[0])) is not None:
        merged[0] = j
        merged.pop()
    if len(merged) < 3:
        return None
    out = []
    for i in range(len(merged)):
        e1, e2 = merged[i], merged[(i + 1) % len(merged)]
        cross = e1[2][0] * e2[2][1] - e1[2][1] * e2[2][0]
        if abs(cross) < math.sin(math.radians(20)):
            # (nearly) parallel neighbours: a step between them, through e2's original start
            q = e2[4]
            out.extend([_project(q, e1), _project(q, e2)])
            continue
        m = np.array([e1[2], -e2[2]]).T
        t = np.linalg.solve(m, e2[1] - e1[1])
        out.append(e1[1] + t[0] * e1[2])
    ring = np.asarray(out)
    if len(ring) < 3 or not np.isfinite(ring).all():
        return None
    return ring


def _project(p: np.ndarray, e) -> np.ndarray:
    t = np.dot(p - e[1], e[2])
    return e[1] + t * e[2]
