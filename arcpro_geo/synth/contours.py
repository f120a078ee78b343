"""Contour geometry of the synthesiser: the paper's validator, ring clean-up, and child contours.

Contours are ``(n, 2)`` float64 arrays, counter-clockwise, without the closing vertex.

Children (paper §4.2, Fig. 4):

* ``M = 1``: :func:`contract_child` moves selected edges of the parent inward by random distances
  (each new vertex is the intersection of two moved edge lines, so every child edge stays parallel
  to its parent edge and unselected edges stay flush with the parent's facade).
* ``M >= 1``: :func:`cell_children` cuts the parent by its edges at reflex corners, extended into
  the interior, and by lines parallel to its edges at jittered even depths, polygonises the
  arrangement into cells and grows ``M`` disjoint regions of adjacent cells; each region's
  outline is one child.

The validator (paper §5.1) accepts a contour when it is simple, every corner angle lies in
``[min_angle, max_angle]`` and the longest edge is less than ``max_edge_ratio`` times the shortest;
a child's area must also be within ``child_area_frac`` of its parent's. We add a clearance rule
(no vertex closer than 1 % of sqrt(area) to an edge it does not belong to) so that unions of cells
that meet in a single point, which are simple only up to rounding, are rejected too. For the
corner angle we use the angle between the two edges meeting at the vertex, ``min(θ, 360° - θ)``
of the interior angle ``θ``: that makes a right-angled reflex corner (270°, every L-shape has
one) count as 90°, and rejects both spikes and near-collinear vertices, which is the purpose of
the rule.
"""
from __future__ import annotations

import bisect
import itertools
import math

import numpy as np
import shapely
from shapely.geometry import Polygon

from arcpro_geo.dsl.rings import next_rows as nxt, prev_rows as prv

_COLLINEAR_SIN = 1e-6  # |sin| of a turn below which a vertex counts as collinear
#: Smallest vertex-to-other-edge distance, of sqrt(area): rejects pinched rings and slivers that
#: would touch themselves once rounded or quantised.
MIN_CLEARANCE_FRAC = 0.01
#: Relative slack kept from the validator's bounds while generating (see valid_contour).
GENERATION_MARGIN = 1e-3


def pick(rng: np.random.Generator, weights) -> int:
    """Index drawn with probability proportional to ``weights`` (Generator.choice with ``p`` is
    twenty times slower for the handful of options used here)."""
    acc = list(itertools.accumulate(float(w) for w in weights))
    return min(bisect.bisect_right(acc, rng.random() * acc[-1]), len(acc) - 1)


def some(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    """``k`` distinct indices of ``range(n)`` in random order."""
    return rng.permutation(n)[:k]


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])


def signed_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    x1, y1 = nxt(x), nxt(y)
    return 0.5 * float(x @ y1 - x1 @ y)


def clean_ring(xy, eps: float = 1e-7) -> np.ndarray:
    """Drop the closing vertex, repeated vertices and collinear vertices; orient counter-clockwise.

    Plain Python on purpose: rings have a handful of vertices, where numpy's per-call overhead
    dominates."""
    pts = np.asarray(xy, dtype=np.float64).tolist()
    if len(pts) > 1 and abs(pts[0][0] - pts[-1][0]) <= eps and abs(pts[0][1] - pts[-1][1]) <= eps:
        pts.pop()
    changed = True
    while changed and len(pts) >= 3:
        changed = False
        dedup = [p for k, p in enumerate(pts)
                 if abs(p[0] - pts[k - 1][0]) > eps or abs(p[1] - pts[k - 1][1]) > eps]
        if len(dedup) != len(pts):
            pts, changed = dedup, True
            continue
        n = len(pts)
        out = []
        for k in range(n):
            (x0, y0), (x1, y1), (x2, y2) = pts[k - 1], pts[k], pts[(k + 1) % n]
            ax, ay, bx, by = x1 - x0, y1 - y0, x2 - x1, y2 - y1
            cross = ax * by - ay * bx
            if abs(cross) <= _COLLINEAR_SIN * math.hypot(ax, ay) * math.hypot(bx, by) and ax * bx + ay * by > 0:
                continue
            out.append(pts[k])
        if len(out) != n:
            pts, changed = out, True
    ring = np.array(pts, dtype=np.float64).reshape(-1, 2)
    if len(ring) >= 3 and signed_area(ring) < 0:
        ring = ring[::-1].copy()
    return ring


def corner_angles_deg(xy: np.ndarray) -> np.ndarray:
    """Angle between the two edges at each vertex, in [0, 180] (180 = straight on)."""
    a = prv(xy) - xy  # to the previous vertex
    b = nxt(xy) - xy  # to the next vertex
    cos = (a * b).sum(axis=1) / (_norm(a) * _norm(b) + 1e-300)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def edge_lengths(xy: np.ndarray) -> np.ndarray:
    return _norm(nxt(xy) - xy)


def is_simple(xy: np.ndarray) -> bool:
    return bool(shapely.is_simple(shapely.linearrings(xy)))


def clearance(xy: np.ndarray) -> float:
    """Smallest distance from a vertex to an edge not incident to it: zero for a ring that
    touches itself (a pinch), small for parts that nearly touch."""
    n = len(xy)
    if n < 4:
        return math.inf
    a, b = xy, nxt(xy)  # edge j: a[j] -> b[j]
    ab = b - a
    ap = xy[:, None, :] - a[None, :, :]  # (vertex, edge, 2)
    t = np.clip((ap * ab[None]).sum(-1) / (ab * ab).sum(-1)[None], 0.0, 1.0)
    r = ap - t[..., None] * ab[None]
    d = r[..., 0] * r[..., 0] + r[..., 1] * r[..., 1]  # squared
    idx = np.arange(n)
    d[idx, idx] = np.inf  # edge starting at the vertex
    d[idx, (idx - 1) % n] = np.inf  # edge ending at the vertex
    return math.sqrt(float(d.min()))


def valid_contour(xy: np.ndarray, cfg, parent_area: float | None = None, min_feature: float = 0.0,
                  margin: float = GENERATION_MARGIN) -> bool:
    """The paper's validator plus the grammar's vertex limit (see the module docstring).

    ``min_feature`` (metres) is a floor on edge lengths and clearance (see
    ``trees.representable``). ``margin`` tightens the bounds (relative; angles by 100x it in
    degrees): generated contours keep clear of the limits, so that rounding the program's
    coordinates cannot push them over; pass 0 to test the rules exactly. The per-vertex rules
    run as one plain-Python pass (cheap, and most rejections happen there); clearance and
    simplicity, the costly ones, run last."""
    n = len(xy)
    if n < 3 or n > cfg.max_vertices:
        return False
    pts = xy.tolist()
    area2 = 0.0
    lmin, lmax = math.inf, 0.0
    slack_deg = 100.0 * margin
    cos_hi = math.cos(math.radians(cfg.min_angle_deg + slack_deg))  # angle >= min  <=>  cos <= cos_hi
    cos_lo = math.cos(math.radians(cfg.max_angle_deg - slack_deg))
    for k in range(n):
        (x0, y0), (x1, y1), (x2, y2) = pts[k - 1], pts[k], pts[(k + 1) % n]
        area2 += x1 * y2 - x2 * y1
        ax, ay, bx, by = x0 - x1, y0 - y1, x2 - x1, y2 - y1
        la, lb = math.hypot(ax, ay), math.hypot(bx, by)
        if lb <= 0.0:
            return False
        lmin, lmax = min(lmin, lb), max(lmax, lb)
        c = (ax * bx + ay * by) / (la * lb)
        if c > cos_hi or c < cos_lo:
            return False
    area = 0.5 * area2
    if area <= 0 or lmax >= cfg.max_edge_ratio * (1.0 - margin) * lmin or lmin < min_feature:
        return False
    if parent_area is not None:
        lo, hi = cfg.child_area_frac
        if not lo * (1.0 + margin) * parent_area <= area <= hi * (1.0 - margin) * parent_area:
            return False
    if clearance(xy) < max(MIN_CLEARANCE_FRAC * math.sqrt(area), min_feature):
        return False
    return is_simple(xy)


def inside(child: np.ndarray, parent_poly: Polygon, tol: float) -> bool:
    return bool(parent_poly.buffer(tol, join_style="mitre").covers(Polygon(child)))


# --- M = 1: contract edges ------------------------------------------------------------------------
def _line_intersections(p: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Vertex i = intersection of line i-1 and line i (lines ``p_k + t d_k``)."""
    p0, d0 = prv(p), prv(d)
    cross = d0[:, 0] * d[:, 1] - d0[:, 1] * d[:, 0]
    w = p - p0
    t = (w[:, 0] * d[:, 1] - w[:, 1] * d[:, 0]) / np.where(np.abs(cross) < 1e-12, np.nan, cross)
    return p0 + t[:, None] * d0


def contract_child(parent: np.ndarray, rng: np.random.Generator, cfg, min_inset: float,
                   min_feature: float = 0.0) -> np.ndarray | None:
    """One child by moving a random subset of the parent's edges inward by random distances.

    Half the time every edge moves (a tower set back on all sides), otherwise 1..n-1 edges move
    (a setback on some facades, the others flush). Returns None when the result fails the
    validator or leaves its parent; the caller retries.
    """
    n = len(parent)
    area = signed_area(parent)
    scale = math.sqrt(area)
    edge = nxt(parent) - parent
    direction = edge / _norm(edge)[:, None]
    inward = np.column_stack([-direction[:, 1], direction[:, 0]])  # left of a CCW edge
    # depth of the parent behind each edge: distances are fractions of it, so that thin and
    # elongated parents get proportionate setbacks
    depth = ((parent[None, :, :] - parent[:, None, :]) * inward[:, None, :]).sum(-1).max(axis=1)
    if rng.random() < 0.5:
        selected = np.ones(n, dtype=bool)
        frac = rng.uniform(0.05, 0.3, size=n)
    else:
        selected = np.zeros(n, dtype=bool)
        selected[some(rng, n, int(rng.integers(1, n)))] = True
        frac = rng.uniform(0.15, 0.65, size=n)
    dist = np.where(selected, np.maximum(frac * depth, min_inset), 0.0)
    poly = None
    for shrink in (1.0, 0.6, 0.35):  # an edge that vanished asks for smaller setbacks, not new ones
        d = dist * shrink if shrink < 1.0 else dist
        d = np.where(selected, np.maximum(d, min_inset), 0.0)
        child = _line_intersections(parent + d[:, None] * inward, direction)
        if not np.isfinite(child).all():
            return None
        new_edge = nxt(child) - child
        if ((new_edge * direction).sum(axis=1) <= 1e-9).any():  # an edge flipped or vanished
            continue
        child = clean_ring(child)
        if len(child) < 3:
            continue
        child_area = signed_area(child)
        if child_area > cfg.child_area_frac[1] * area:
            return None  # smaller setbacks only make it larger
        if not valid_contour(child, cfg, parent_area=area, min_feature=min_feature):
            continue  # too small, or a short edge / sharp corner that smaller setbacks may avoid
        poly = poly or Polygon(parent)
        return child if inside(child, poly, 1e-6 * scale) else None
    return None


# --- M >= 1: planar bisection into cells --------------------------------------------------------
def _cut_lines(parent: np.ndarray, rng: np.random.Generator, span: float, m: int) -> list[np.ndarray]:
    """Segments long enough to cross the parent.

    The parent's edges at reflex corners, extended into the interior (up to four), plus one
    or two families of lines parallel to parent edges (a random edge chosen by length, and the
    edge most across it), spaced evenly with jitter through the parent's depth, so that ``m``
    children find cells of balanced size."""
    n = len(parent)
    edge = nxt(parent) - parent
    length = _norm(edge)
    direction = edge / length[:, None]
    inward = np.column_stack([-direction[:, 1], direction[:, 0]])
    prev = prv(edge)
    reflex = np.flatnonzero((prev[:, 0] * edge[:, 1] - prev[:, 1] * edge[:, 0]) < 0)  # vertex i
    segs: list[np.ndarray] = []
    # extensions of the two edges at each reflex corner, as rays starting exactly at the corner
    # (a full line through the corner would be noded a rounding error away from it)
    rays = [(int(i), direction[i - 1]) for i in reflex] + [(int(i), -direction[i]) for i in reflex]
    if len(rays) > 4:
        rays = [rays[k] for k in sorted(some(rng, len(rays), 4).tolist())]
    for i, d in rays:
        segs.append(np.array([parent[i], parent[i] + span * d]))
    a = pick(rng, length)
    b = int(np.argmax(np.abs(direction[:, 0] * direction[a, 1] - direction[:, 1] * direction[a, 0])))
    k_a = int(rng.integers(max(1, m - 1), m + 1))
    k_b = int(rng.integers(0, 2 if m <= 2 else 3))
    if (k_a + 1) * (k_b + 1) < m + (1 if rays else 0):
        k_b += 1
    for e, k in ((a, k_a), (b, k_b)):
        depth = float(((parent - parent[e]) @ inward[e]).max())
        for j in range(1, k + 1):
            p = parent[e] + (j + rng.uniform(-0.3, 0.3)) / (k + 1) * depth * inward[e]
            segs.append(np.array([p - span * direction[e], p + span * direction[e]]))
    return segs


def bisect_cells(parent: np.ndarray, rng: np.random.Generator, m: int = 2) -> tuple[list[np.ndarray], np.ndarray]:
    """Cells of the parent cut by :func:`_cut_lines`: raw rings (any orientation, nodes of
    neighbouring cells kept, so that adjacent cells share identical segments) and the shapely
    polygons themselves."""
    poly = Polygon(parent)
    lo, hi = parent.min(axis=0), parent.max(axis=0)
    span = 2.0 * float(np.linalg.norm(hi - lo)) + 1.0
    segs = shapely.linestrings(_cut_lines(parent, rng, span, m))
    # node the whole lines with the ring (clipping first leaves end points a rounding error off
    # the ring, and polygonize drops such dangles); keep the faces inside the parent
    noded = shapely.union_all(np.concatenate([[poly.exterior], segs]))
    cells = shapely.get_parts(shapely.polygonize(shapely.get_parts(noded)))
    cells = cells[shapely.area(cells) > 1e-3 * poly.area]
    shapely.prepare(poly)
    cells = cells[shapely.contains_xy(poly, *shapely.get_coordinates(shapely.point_on_surface(cells)).T)]
    # raw rings, counter-clockwise, closing vertex dropped, collinear nodes kept: after noding,
    # neighbours share exactly equal segments
    xy, which = shapely.get_coordinates(shapely.get_exterior_ring(cells), return_index=True)
    bounds = np.flatnonzero(np.diff(which)) + 1
    rings = []
    for r in np.split(xy, bounds):
        ring = [tuple(v) for v in r[:-1].tolist()]
        area2 = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(ring, ring[1:] + ring[:1]))
        rings.append(ring if area2 > 0 else ring[::-1])
    return rings, cells


def _adjacency(cells: list[list[tuple]]) -> list[set[int]]:
    """Cells sharing a boundary segment (after noding, shared segments have equal end points)."""
    owner: dict[tuple, list[int]] = {}
    for k, ring in enumerate(cells):
        for a, b in zip(ring, ring[1:] + ring[:1]):
            owner.setdefault((a, b) if a < b else (b, a), []).append(k)
    adj: list[set[int]] = [set() for _ in cells]
    for ks in owner.values():
        if len(ks) == 2:
            adj[ks[0]].add(ks[1])
            adj[ks[1]].add(ks[0])
    return adj


def _union_ring(cells: list[list[tuple]], members: list[int]) -> np.ndarray | None:
    """Outline of a union of adjacent cells by cancelling shared segments (CCW rings traverse a
    shared segment in opposite directions); None unless the outline is one ring that never
    touches itself (no hole, no pinch, connected)."""
    segs: dict[tuple, tuple] = {}
    for k in members:
        ring = cells[k]
        for a, b in zip(ring, ring[1:] + ring[:1]):
            if (b, a) in segs:
                del segs[(b, a)]
            else:
                segs[(a, b)] = b
    succ: dict[tuple, tuple] = {}
    for a, b in segs:
        if a in succ:
            return None  # two boundary loops meet at a vertex
        succ[a] = b
    start = next(iter(succ))
    out = [start]
    v = succ[start]
    while v != start:
        out.append(v)
        v = succ.get(v)
        if v is None or len(out) > len(succ):
            return None
    if len(out) != len(succ):
        return None  # more than one loop: a hole or disconnected cells
    return np.array(out, dtype=np.float64)


def _seeds(areas, m, parent_area, cfg, rng) -> list[int]:
    """``m`` random seed cells, never one already larger than a child may be."""
    limit = cfg.child_area_frac[1] * parent_area
    ok = [k for k, a in enumerate(areas) if a <= limit]
    return [ok[k] for k in rng.permutation(len(ok))[:m].tolist()]


def _grow(cells, areas, adj, m, parent_area, rng, cfg) -> list[list[int]]:
    """``m`` disjoint regions of adjacent cells grown round-robin from random seeds, each up to a
    random target area (never past the validator's upper bound). ``areas`` is a list."""
    lo, hi = cfg.child_area_frac
    cap = hi * parent_area
    free = [True] * len(cells)
    regions: list[list[int]] = []
    sums: list[float] = []
    targets = []
    for s in _seeds(areas, m, parent_area, cfg, rng):
        regions.append([s])
        sums.append(areas[s])
        free[s] = False
        targets.append(rng.uniform(lo, min(hi, 0.95 / m)) * parent_area)
    grown = True
    while grown:
        grown = False
        for r, members in enumerate(regions):
            area = sums[r]
            if area >= targets[r]:
                continue
            cand = sorted({j for i in members for j in adj[i] if free[j] and area + areas[j] <= cap})
            if cand:
                j = cand[int(rng.integers(len(cand)))]
                members.append(j)
                sums[r] = area + areas[j]
                free[j] = False
                grown = True
    return regions


def _region_contour(cells, polys, areas, members, parent_area, cfg, min_feature=0.0) -> np.ndarray | None:
    if sum(areas[k] for k in members) < cfg.child_area_frac[0] * parent_area:
        return None
    outline = _union_ring(cells, members)
    if outline is None:
        return None
    ring = clean_ring(outline)
    return ring if valid_contour(ring, cfg, parent_area=parent_area, min_feature=min_feature) else None


def cell_children(parent: np.ndarray, m: int, rng: np.random.Generator, cfg, trials: int = 4,
                  min_feature: float = 0.0) -> list[np.ndarray] | None:
    """``m`` disjoint children, each a union of adjacent cells, all passing the validator.

    One arrangement of cuts is tried with ``trials`` different region growths (the cuts are the
    expensive part). Returns None when none yields ``m`` valid regions; the caller retries with
    new cuts or fewer children.
    """
    cells, polys = bisect_cells(parent, rng, m)
    if len(cells) < m:
        return None
    parent_area = signed_area(parent)
    adj = _adjacency(cells)
    areas = shapely.area(polys).tolist()
    for _ in range(trials):
        children = []
        for members in _grow(cells, areas, adj, m, parent_area, rng, cfg):
            ring = _region_contour(cells, polys, areas, members, parent_area, cfg, min_feature)
            if ring is None:
                break
            children.append(ring)
        if len(children) == m:
            return children
    return None
