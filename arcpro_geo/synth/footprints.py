"""Root contours: a procedural footprint generator and a bank of real footprints.

The procedural generator needs no files, so training can run anywhere: rectangles, L, T, U and Z
shapes, general rectilinear outlines (unions of overlapping rectangles) and oblique convex and
concave quads/pentagons/hexagons, each at a random size (longest side log-uniform in
``footprint_size_m``) and rotation. Real footprints (``load_footprint_bank``) come from any file
pyogrio reads (GeoJSON, GeoPackage, Shapefile, ...), are centred, simplified, stripped of holes and
kept when they pass the validator within the vertex limit.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon, box

from .contours import clean_ring, pick, valid_contour

Contour = np.ndarray  # (n, 2) float64, CCW, open ring


# --- procedural shapes (unit-ish frame: width 1 along x, origin at a corner) --------------------
def _rect(rng):
    return np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) * [1.0, rng.uniform(0.3, 1.0)]


def _L(rng):
    d = rng.uniform(0.5, 1.0)
    cw, cd = rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.7) * d
    return np.array([[0, 0], [1, 0], [1, d - cd], [1 - cw, d - cd], [1 - cw, d], [0, d]], float)


def _T(rng):
    d = rng.uniform(0.5, 1.0)
    t = rng.uniform(0.3, 0.6) * d  # bar depth
    s = rng.uniform(0.25, 0.5)  # stem width
    x0 = rng.uniform(0.15, 0.85 - s) if rng.random() < 0.5 else (1 - s) / 2
    return np.array([[x0, 0], [x0 + s, 0], [x0 + s, d - t], [1, d - t], [1, d], [0, d], [0, d - t], [x0, d - t]], float)


def _U(rng):
    d = rng.uniform(0.5, 1.0)
    x0 = rng.uniform(0.2, 0.4)
    x1 = rng.uniform(0.6, 0.8)
    nd = rng.uniform(0.3, 0.7) * d
    return np.array([[0, 0], [1, 0], [1, d], [x1, d], [x1, d - nd], [x0, d - nd], [x0, d], [0, d]], float)


def _Z(rng):
    w1, d1 = rng.uniform(0.55, 0.8), rng.uniform(0.25, 0.5)
    w2, d2 = rng.uniform(0.55, 0.8), rng.uniform(0.25, 0.5)
    ov = rng.uniform(0.15, 0.5) * min(d1, d2)
    u = box(0, 0, w1, d1).union(box(1 - w2, d1 - ov, 1, d1 - ov + d2))  # x-overlap: w1 + w2 > 1
    return np.asarray(u.exterior.coords) if u.geom_type == "Polygon" else None


def _rectilinear(rng):
    """Union of 2-4 overlapping axis-aligned rectangles on a 1/8 grid (the grid keeps edges from
    nearly coinciding, so that the edge-ratio rule rarely rejects; holes rejected)."""
    g = 8
    w0, h0 = int(rng.integers(3, g + 1)), int(rng.integers(2, g))
    shape = box(0, 0, w0, h0)
    for _ in range(int(rng.integers(1, 4))):
        x0, y0, x1, y1 = (int(round(v)) for v in shape.bounds)
        w, h = int(rng.integers(2, 5)), int(rng.integers(2, 5))
        cx, cy = int(rng.integers(x0, x1)), int(rng.integers(y0, y1))
        ox, oy = int(rng.integers(-w + 1, 1)), int(rng.integers(-h + 1, 1))
        shape = shape.union(box(cx + ox, cy + oy, cx + ox + w, cy + oy + h))
    if shape.geom_type != "Polygon" or shape.interiors:
        return None
    return np.asarray(shape.exterior.coords) / g


def _convex(rng, n=None):
    n = int(rng.integers(4, 7)) if n is None else n
    gaps = rng.uniform(0.5, 1.5, size=n)
    theta = np.cumsum(gaps / gaps.sum() * 2 * math.pi)
    r = rng.uniform(0.8, 1.2, size=n)
    aspect = rng.uniform(0.4, 1.0)
    pts = np.column_stack([r * np.cos(theta), aspect * r * np.sin(theta)])
    hull = shapely.convex_hull(shapely.multipoints(pts))
    if hull.geom_type != "Polygon" or len(hull.exterior.coords) - 1 != n:
        return None
    return np.asarray(hull.exterior.coords)


def _concave(rng):
    """A convex 4-6-gon with a V-shaped dent in one edge (a new reflex vertex pushed in from the
    edge's midpoint by 20-80 % of half the edge's length)."""
    pts = _convex(rng, int(rng.integers(4, 7)))
    if pts is None:
        return None
    pts = clean_ring(pts)
    k = int(rng.integers(len(pts)))
    a, b = pts[k], pts[(k + 1) % len(pts)]
    d = b - a
    inward = np.array([-d[1], d[0]])  # left of a CCW edge, |inward| = |d|
    dent = a + rng.uniform(0.3, 0.7) * d + rng.uniform(0.1, 0.4) * inward
    return np.insert(pts, k + 1, dent, axis=0)


_SHAPES = {"rect": _rect, "L": _L, "T": _T, "U": _U, "Z": _Z, "rectilinear": _rectilinear,
           "convex": _convex, "concave": _concave}


def _place(xy: np.ndarray, size: float, angle: float) -> np.ndarray:
    """Scale the longest bbox side to ``size``, centre the bbox at the origin, rotate."""
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    xy = (xy - (lo + hi) / 2) * (size / float((hi - lo).max()))
    c, s = math.cos(angle), math.sin(angle)
    return xy @ np.array([[c, s], [-s, c]])


def procedural_footprint(rng: np.random.Generator, cfg, kind: str | None = None) -> tuple[Contour, str]:
    """A valid random root contour centred at the origin (metres) and the kind that made it."""
    kinds = [k for k, _ in cfg.footprint_weights]
    p = np.array([w for _, w in cfg.footprint_weights], float)
    lo, hi = cfg.footprint_size_m
    for _ in range(cfg.max_attempts):
        k = kind or kinds[pick(rng, p)]
        raw = _SHAPES[k](rng)
        if raw is None:
            continue
        if rng.random() < 0.5:  # mirror: chirality of L/Z/T shapes
            raw = raw * [-1.0, 1.0]
        size = math.exp(rng.uniform(math.log(lo), math.log(hi)))
        xy = clean_ring(_place(clean_ring(raw), size, rng.uniform(0, 2 * math.pi)))
        if valid_contour(xy, cfg):
            return xy, k
    size = math.exp(rng.uniform(math.log(lo), math.log(hi)))
    return clean_ring(_place(_rect(rng), size, rng.uniform(0, 2 * math.pi))), "rect"


# --- real footprints -------------------------------------------------------------------------------
def _polygons(geom):
    if isinstance(geom, Polygon):
        yield geom
    elif isinstance(geom, MultiPolygon):
        yield from geom.geoms
    elif geom is not None and hasattr(geom, "geoms"):
        for g in geom.geoms:
            yield from _polygons(g)


def normalise_footprint(poly: Polygon, cfg, simplify_m: float) -> Contour | None:
    """Exterior ring only, made valid, simplified, centred at its bbox centre; None if it fails
    the validator or exceeds the vertex limit."""
    if poly.is_empty or poly.area <= 0:
        return None
    shell = Polygon(poly.exterior)
    if not shell.is_valid:
        shell = shapely.make_valid(shell)
        parts = [p for p in _polygons(shell) if p.area > 0]
        if not parts:
            return None
        shell = Polygon(max(parts, key=lambda p: p.area).exterior)
    shell = shell.simplify(simplify_m, preserve_topology=True)
    if shell.geom_type != "Polygon" or shell.is_empty:
        return None
    xy = clean_ring(np.asarray(shell.exterior.coords, dtype=np.float64))
    if len(xy) < 3:
        return None
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    xy = xy - (lo + hi) / 2
    return xy if valid_contour(xy, cfg) else None


def load_footprint_bank(paths, cfg=None, simplify_m: float | None = None) -> list[Contour]:
    """Normalised real footprints (metres, centred, CCW, no holes) from vector files.

    Every polygon of every file (MultiPolygons exploded) is normalised by
    :func:`normalise_footprint`; those failing the validator or the vertex limit are left out.
    Raises FileNotFoundError for a missing file and ValueError for a file without polygons.
    """
    from .config import DEFAULT_CONFIG

    cfg = cfg or DEFAULT_CONFIG
    simplify_m = cfg.footprint_simplify_m if simplify_m is None else simplify_m
    out: list[Contour] = []
    for path in paths:
        out.extend(_load_one(str(path), cfg, simplify_m))
    return out


def _load_one(path: str, cfg, simplify_m: float) -> list[Contour]:
    import pyogrio

    if not Path(path).exists():
        raise FileNotFoundError(f"footprint file not found: {path}")
    df = pyogrio.read_dataframe(path, read_geometry=True, columns=[])
    if df.crs is not None and df.crs.is_geographic:
        raise ValueError(f"{path}: footprints are in a geographic CRS ({df.crs.to_string()}); "
                         "a projected CRS in metres is needed")
    polys = [p for g in df.geometry.values for p in _polygons(g)]
    if not polys:
        raise ValueError(f"{path}: no polygon geometries")
    return [xy for xy in (normalise_footprint(p, cfg, simplify_m) for p in polys) if xy is not None]


@functools.lru_cache(maxsize=8)
def cached_bank(paths: tuple[str, ...], cfg) -> tuple[Contour, ...]:
    """The bank for a configuration, loaded once per process (DataLoader workers each load it
    once, then sample from memory)."""
    return tuple(load_footprint_bank(paths, cfg))


def bank_footprint(rng: np.random.Generator, cfg) -> Contour | None:
    """A random real footprint from ``cfg.footprint_paths``, randomly rotated (and mirrored),
    rescaled only if its size falls outside ``footprint_size_m``."""
    bank = cached_bank(cfg.footprint_paths, cfg)
    if not bank:
        return None
    xy = bank[int(rng.integers(len(bank)))]
    if rng.random() < 0.5:
        xy = clean_ring(xy * [-1.0, 1.0])
    size = float((xy.max(axis=0) - xy.min(axis=0)).max())
    lo, hi = cfg.footprint_size_m
    target = min(max(size, lo), hi)
    return clean_ring(_place(xy, target, rng.uniform(0, 2 * math.pi)))


def root_footprint(rng: np.random.Generator, cfg) -> tuple[Contour, str]:
    """A root contour from the bank (probability ``footprint_bank_prob`` when paths are
    configured) or from the procedural generator; returns the contour and its kind."""
    if cfg.footprint_paths and rng.random() < cfg.footprint_bank_prob:
        xy = bank_footprint(rng, cfg)
        if xy is not None:
            return xy, "real"
    return procedural_footprint(rng, cfg)
