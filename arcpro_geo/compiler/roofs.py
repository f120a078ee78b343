"""Pitched roofs as exact solids: a layer's prism with its roof on top, built directly in float64.

A roof is a height field ``r(x, y)`` over the layer's contour ``P``, measured above the eave plane
(base + h): the lower envelope ``min_i p_i(x, y)`` of a few planes ``p_i = a_i x + b_i y + c_i``.

* **shed** (edge k): with ``d`` the distance from edge k's line towards the inside (the direction
  of edge k turned left) and ``d_min, d_max`` its range over the contour's vertices, one plane
  ``rise * (d - d_min) / (d_max - d_min)``: zero on edge k's line (``d_min = 0`` whenever edge k lies
  on the contour's convex hull, always for a convex contour), ``rise`` at the farthest vertex.
* **gable** (edge k): two planes meeting in the ridge ``d = (d_min + d_max) / 2``, parallel to edge
  k at the middle of the contour's extent across it, where the rise is reached; zero on the lines
  ``d = d_min`` and ``d = d_max``. Exact for any simple contour.
* **hip**: one plane per edge, rising from the edge with one common slope, chosen so the highest
  point (the centre of the largest inscribed circle, where the ridge is) is at ``rise``; their
  lower envelope is the straight skeleton of a convex contour. Convex contours only.
* **pyramid**: one plane per edge through the edge and the apex above the contour's area centroid
  at ``rise``. Convex contours only.

For a non-convex contour hip and pyramid are refused (:func:`~arcpro_geo.dsl.roofcheck.roof_problem`): the lower envelope of
equal-slope planes is not a hip roof at reflex corners.

The roof's planar subdivision (one region per plane where it is the lowest) is computed in 2D with
shared vertices: the walls' top edges, the regions' borders and the contour's split points use the
same coordinates, so the closed solid is watertight by construction.
"""
from __future__ import annotations

from dataclasses import dataclass

import mapbox_earcut
import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from arcpro_geo.dsl.program import Roof
from arcpro_geo.dsl.roofcheck import CONVEX_ONLY, is_convex, roof_problem  # noqa: F401 (re-exported)

from .errors import CompileError

@dataclass(frozen=True)
class RoofShape:
    """The planar subdivision of a roof over a contour (local 2D coordinates)."""

    points: np.ndarray  # (M, 2): the contour's vertices first (same order), then added points
    height: np.ndarray  # (M,) roof height above the eave plane at each point
    planes: np.ndarray  # (K, 3) a, b, c of r = a x + b y + c
    regions: tuple[tuple[int, tuple[int, ...]], ...]  # (plane index, CCW ring of point ids)

    def value(self, xy: np.ndarray) -> np.ndarray:
        """``r`` at the points ``xy`` ((N, 2)): the lower envelope of the planes."""
        return (xy @ self.planes[:, :2].T + self.planes[:, 2]).min(axis=1)


def _edge_frame(c: np.ndarray, k: int) -> tuple[np.ndarray, float, np.ndarray]:
    """Inward unit normal of edge k, its offset (d = n . x - off) and d at every vertex."""
    p, q = c[k], c[(k + 1) % len(c)]
    u = (q - p) / np.linalg.norm(q - p)
    n = np.array([-u[1], u[0]])
    off = float(n @ p)
    return n, off, c @ n - off


def _plane(n: np.ndarray, off: float, d0: float, slope: float) -> np.ndarray:
    """r = slope * (d - d0) as (a, b, c)."""
    return np.array([slope * n[0], slope * n[1], -slope * (off + d0)])


def roof_shape(contour, roof: Roof) -> RoofShape:
    """The subdivision of ``roof`` over the CCW ``contour`` (check :func:`roof_problem` first)."""
    c = np.asarray(contour, dtype=np.float64)
    problem = roof_problem(c, roof)
    if problem:
        raise CompileError("invalid_program", problem)
    scale = float(np.ptp(c, axis=0).max())
    rise = float(roof.rise)
    if roof.type in ("shed", "gable"):
        n, off, d = _edge_frame(c, roof.edge)
        dmin, dmax = float(d.min()), float(d.max())
        if roof.type == "shed":
            planes = _plane(n, off, dmin, rise / (dmax - dmin))[None]
            return _finish(c, planes, [(0, tuple(range(len(c))))], [], rise, scale)
        dmid = 0.5 * (dmin + dmax)
        planes = np.stack([_plane(n, off, dmin, rise / (dmid - dmin)), _plane(n, off, dmax, -rise / (dmax - dmid))])
        return _split_by_ridge(c, n, off, d, dmid, planes, rise, scale)
    if roof.type == "hip":
        unit = _unit_hip(c)
        shape = _envelope(c, unit, None, scale)
        top = float(shape.height.max())
        planes = unit * (rise / top)
        return RoofShape(shape.points, np.minimum(shape.height * (rise / top), rise), planes, shape.regions)
    # pyramid: through every edge and the apex above the area centroid
    apex = np.asarray(Polygon(c).centroid.coords[0])
    planes = []
    for k in range(len(c)):
        n, off, _ = _edge_frame(c, k)
        planes.append(_plane(n, off, 0.0, rise / float(n @ apex - off)))
    return _envelope(c, np.stack(planes), (apex, rise), scale)


def _unit_hip(c: np.ndarray) -> np.ndarray:
    return np.stack([_plane(*_edge_frame(c, k)[:2], 0.0, 1.0) for k in range(len(c))])


def inscribed_radius(contour) -> float:
    """The radius of the largest circle inside a convex contour: the height of its unit-slope hip
    roof's ridge (the highest vertex of the lower envelope of the unit-slope edge planes)."""
    c = np.asarray(contour, dtype=np.float64)
    return float(_envelope(c, _unit_hip(c), None, float(np.ptp(c, axis=0).max())).height.max())


def _clip(poly: list[np.ndarray], a: float, b: float, c: float) -> list[np.ndarray]:
    """Sutherland-Hodgman: the part of a convex polygon where ``a x + b y + c <= 0``."""
    out = []
    m = len(poly)
    for i in range(m):
        p, q = poly[i], poly[(i + 1) % m]
        fp, fq = a * p[0] + b * p[1] + c, a * q[0] + b * q[1] + c
        if fp <= 0:
            out.append(p)
        if (fp < 0 < fq) or (fq < 0 < fp):
            t = fp / (fp - fq)
            out.append(p + t * (q - p))
    return out


def _envelope(c: np.ndarray, planes: np.ndarray, apex, scale: float) -> RoofShape:
    """Lower envelope of ``planes`` over a convex contour: each plane's region by clipping."""
    rings = []
    for i in range(len(planes)):
        poly = [p.copy() for p in c]
        for j in range(len(planes)):
            if j != i and poly:
                diff = planes[i] - planes[j]
                poly = _clip(poly, *diff)
        rings.append((i, poly))
    extra = [] if apex is None else [apex[0]]
    shape = _finish(c, planes, rings, extra, None, scale)
    if apex is not None:  # the apex is exactly at the rise
        h = shape.height.copy()
        h[len(c)] = apex[1]
        shape = RoofShape(shape.points, np.minimum(h, apex[1]), shape.planes, shape.regions)
    return shape


def _split_by_ridge(c, n, off, d, dmid, planes, rise, scale) -> RoofShape:
    """A gable's two sides: the contour cut by the ridge line (any simple contour)."""
    m = len(c)
    ridge_pts = []
    tol = 1e-9 * max(scale, 1e-9)
    side = np.where(np.abs(d - dmid) <= tol, 0.0, np.sign(d - dmid))  # vertices on the ridge: 0
    for i in range(m):
        j = (i + 1) % m
        if side[i] * side[j] < 0:
            t = (dmid - d[i]) / (d[j] - d[i])
            ridge_pts.append(c[i] + t * (c[j] - c[i]))
    rings = []
    if is_convex([tuple(p) for p in c]):  # each side is one convex piece: clip directly
        for side, sign in enumerate((1.0, -1.0)):  # d <= dmid, then d >= dmid
            piece = _clip([p.copy() for p in c], sign * n[0], sign * n[1], -sign * (off + dmid))
            if len(piece) >= 3:
                rings.append((side, np.asarray(piece)))
        return _finish(c, planes, rings, ridge_pts, None, scale, ridge=(n, off, dmid, rise))
    poly = Polygon(c)
    u = np.array([n[1], -n[0]])
    big = 4.0 * scale + abs(off) + abs(dmid)
    centre = c.mean(axis=0)
    for side, (lo, hi) in enumerate(((-big, dmid), (dmid, big))):
        # the half-plane lo <= d <= hi as a large rectangle along the ridge
        s0, s1 = float(u @ centre) - big, float(u @ centre) + big
        box = Polygon([u * s + n * (t + off) for s, t in ((s0, lo), (s1, lo), (s1, hi), (s0, hi))])
        piece = poly.intersection(box)
        for g in getattr(piece, "geoms", [piece]):
            if g.geom_type == "Polygon" and g.area > 1e-12 * scale * scale:
                ext = np.asarray(orient(g, 1.0).exterior.coords)[:-1]
                rings.append((side, ext))
    shape = _finish(c, planes, rings, ridge_pts, None, scale, ridge=(n, off, dmid, rise))
    return shape


def _finish(c, planes, rings, extra, rise, scale, ridge=None) -> RoofShape:
    """Merge the regions' vertices into one point set (contour vertices exact, then ``extra``),
    put every point lying on a region's edge into that edge (no T-junctions) and lift them."""
    tol = 1e-9 * max(scale, 1e-9)
    snap = 1e-6 * max(scale, 1e-9)
    cap = len(c) + len(extra) + sum(len(r) for _, r in rings)
    arr = np.empty((cap, 2))
    arr[: len(c)] = c
    count = len(c)
    for p in extra:
        arr[count] = p
        count += 1

    def index_of(p) -> int:
        nonlocal count
        dist = np.abs(arr[:count, 0] - p[0]) + np.abs(arr[:count, 1] - p[1])
        k = int(np.argmin(dist))
        if dist[k] <= tol:
            return k
        if ridge is not None:  # a gable's pieces may only add points on the ridge line
            # GEOS cuts the contour with the ridge's half-plane boxes; where a contour edge runs
            # nearly along the ridge that intersection is ill-conditioned and lands up to ~1e-7 of
            # the extent off the point it means. Known points are further apart than the weld's
            # feature length (1e-3 of the extent), so the nearest within 1e-6 is unambiguous.
            if dist[k] <= snap:
                return k
            raise CompileError("roof_failed", f"a roof region has an unexpected vertex {tuple(p)}")
        arr[count] = p
        count += 1
        return count - 1

    id_rings = []
    for plane, ring in rings:
        if isinstance(ring, tuple):
            ids = list(ring)
        else:
            ids = [index_of(p) for p in ring]
        ids = [k for i, k in enumerate(ids) if k != ids[i - 1]] if len(ids) > 1 else ids
        if len(set(ids)) >= 3:
            id_rings.append((plane, ids))
    P = arr[:count].copy()
    regions = []
    inside_all = _ring_between(P, [ids for _, ids in id_rings], tol)
    for (plane, ids), inside in zip(id_rings, inside_all):
        out = []
        for a, extra_ids in zip(ids, inside):
            out.append(a)
            out.extend(extra_ids)
        ring2 = P[out]
        area = 0.5 * float(np.dot(ring2[:, 0], np.roll(ring2[:, 1], -1)) - np.dot(np.roll(ring2[:, 0], -1), ring2[:, 1]))
        if area > 1e-12 * scale * scale:
            regions.append((plane, tuple(out)))
    if not regions:
        raise CompileError("roof_failed", "the roof has no face")
    height = (P @ planes[:, :2].T + planes[:, 2]).min(axis=1)
    height = np.maximum(height, 0.0)
    if ridge is not None:  # points on the ridge are at the rise exactly
        n, off, dmid, r = ridge
        on = np.abs(P @ n - off - dmid) <= tol
        height[on] = r
        height = np.minimum(height, r)
    if rise is not None:
        height = np.minimum(height, rise)
    height[: len(c)] = np.maximum(height[: len(c)], 0.0)
    return RoofShape(P, height, planes, tuple(regions))


def _ring_between(P: np.ndarray, rings: list[list[int]], tol: float) -> list[list[list[int]]]:
    """For every edge ids[i] -> ids[i+1] of every ring, the ids of the points strictly inside it
    (within ``tol`` of the segment), ordered along it; all rings' edges in one vectorised pass."""
    start = np.array([k for ids in rings for k in ids])
    end = np.array([ids[(i + 1) % len(ids)] for ids in rings for i in range(len(ids))])
    a, d = P[start], P[end] - P[start]
    length2 = np.einsum("ij,ij->i", d, d)
    rel = P[None, :, :] - a[:, None, :]  # (E, M, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("emk,ek->em", rel, d) / length2[:, None]
        off = np.abs(rel[..., 0] * d[:, None, 1] - rel[..., 1] * d[:, None, 0]) / np.sqrt(length2)[:, None]
    hit = (off <= tol) & (t > 1e-12) & (t < 1 - 1e-12) & (length2[:, None] > 0)
    hit[np.arange(len(start)), start] = False
    hit[np.arange(len(start)), end] = False
    rows, cols = np.nonzero(hit)
    per_edge: list[list[int]] = [[] for _ in range(len(start))]
    for e in np.unique(rows):
        ks = cols[rows == e]
        per_edge[e] = [int(k) for k in ks[np.argsort(t[e, ks])]]
    out, pos = [], 0
    for ids in rings:
        out.append(per_edge[pos:pos + len(ids)])
        pos += len(ids)
    return out


def _region_triangles(P: np.ndarray, ring: list[int], tol: float) -> np.ndarray:
    """Triangles of a roof region: a fan when it is strictly convex (every corner turns left by
    more than ``tol``), else the general triangulation (which keeps vertices on straight edges)."""
    from .merge import _triangulate

    q = P[ring]
    a = q - np.roll(q, 1, axis=0)
    b = np.roll(q, -1, axis=0) - q
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    if np.all(cross > tol * (np.hypot(a[:, 0], a[:, 1]) + np.hypot(b[:, 0], b[:, 1]))):
        return np.array([[ring[0], ring[i], ring[i + 1]] for i in range(1, len(ring) - 1)], dtype=np.int64)
    return _triangulate(P, [ring], tol)


def _points_on_edges(c: np.ndarray, P: np.ndarray, tol: float) -> list[list[int]]:
    """Per contour edge, the ids of the added points (not contour vertices) strictly inside it,
    ordered along it."""
    n = len(c)
    out: list[list[int]] = [[] for _ in range(n)]
    extra = P[n:]
    if len(extra) == 0:
        return out
    for e in range(n):
        a, d = c[e], c[(e + 1) % n] - c[e]
        length2 = float(d @ d)
        rel = extra - a
        t = rel @ d / length2
        off = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / np.sqrt(length2)
        hit = np.flatnonzero((off <= tol) & (t > 1e-12) & (t < 1 - 1e-12))
        out[e] = [int(n + k) for k in hit[np.argsort(t[hit])]]
    return out


def layer_solid(contour, z0: float, h: float, roof: Roof) -> tuple[np.ndarray, np.ndarray, RoofShape]:
    """A closed, outward triangle mesh of the prism ``contour x [z0, z0 + h]`` with ``roof`` on
    top: vertices (V, 3), triangles (T, 3) and the roof's subdivision."""
    from .merge import _triangulate

    c = np.asarray(contour, dtype=np.float64)
    n = len(c)
    shape = roof_shape(c, roof)
    P, r = shape.points, shape.height
    eave = z0 + h
    verts = np.concatenate([np.column_stack([c, np.full(n, z0)]), np.column_stack([P, eave + r])])
    top = lambda k: n + k  # noqa: E731
    tris = []
    tol = 1e-9 * max(float(np.ptp(c, axis=0).max()), h)
    bottom = np.asarray(mapbox_earcut.triangulate_float64(c, np.array([n], dtype=np.uint32)), dtype=np.int64).reshape(-1, 3)
    tris.append(bottom[:, ::-1])
    for _, ring in shape.regions:
        tris.append(_region_triangles(P, list(ring), tol) + n)
    on_edge = _points_on_edges(c, P, tol)
    for e in range(n):
        f = (e + 1) % n
        # the wall is convex (straight bottom, vertical sides, a concave roof line on top): a fan
        # from its bottom corner e has no degenerate triangle
        ring = [e, f, top(f)] + [top(k) for k in reversed(on_edge[e])] + [top(e)]
        tris.append(np.array([[e, ring[i], ring[i + 1]] for i in range(1, len(ring) - 1)], dtype=np.int64))
    faces = np.concatenate(tris).astype(np.int64)
    return verts, faces, shape


def roof_volume(shape: RoofShape) -> float:
    """Volume between the eave plane and the roof: each region's area times its plane's value at
    the region's centroid (exact for a linear function)."""
    total = 0.0
    for plane, ring in shape.regions:
        g = Polygon(shape.points[list(ring)])
        cx, cy = g.centroid.coords[0]
        a, b, c = shape.planes[plane]
        total += g.area * (a * cx + b * cy + c)
    return float(total)


def iso_section(contour, shape: RoofShape, t: float) -> Polygon:
    """The part of the contour where the roof is at least ``t`` above the eaves."""
    poly = Polygon(contour)
    if t <= 0:
        return poly
    c = np.asarray(contour, dtype=np.float64)
    span = 4.0 * float(np.ptp(c, axis=0).max()) + 1.0
    lo = c.min(axis=0) - span
    hi = c.max(axis=0) + span
    region = [np.array([lo[0], lo[1]]), np.array([hi[0], lo[1]]), np.array([hi[0], hi[1]]), np.array([lo[0], hi[1]])]
    for a, b, cc in shape.planes:  # a x + b y + c >= t  <=>  -a x - b y + (t - c) <= 0
        region = _clip(region, -a, -b, t - cc)
        if len(region) < 3:
            return Polygon()
    pts = [region[0]]
    for p in region[1:]:  # a cut through a corner repeats it: drop repeats, keep the shape
        if np.abs(p - pts[-1]).max() > 1e-12 * span:
            pts.append(p)
    if len(pts) > 1 and np.abs(pts[0] - pts[-1]).max() <= 1e-12 * span:
        pts.pop()
    if len(pts) < 3:
        return Polygon()
    cut = Polygon(pts)
    if not cut.is_valid:
        cut = shapely.make_valid(cut)
    if cut.area == 0:
        return Polygon()
    return shapely.intersection(poly, cut)
