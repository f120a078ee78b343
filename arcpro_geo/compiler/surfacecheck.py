"""The surfaces as a city file will carry them: still a valid solid once vertices are rounded.

The city files quantise vertices to millimetres and merge those within one unit of each other
(export/cityjson.py, ``VertexPool``), as val3dity does with its 1 mm snap tolerance. A mesh that is
closed and exact in float64 can stop being a valid solid there: a wall strip 0.4 mm high collapses
and folds its face (val3dity 204), a ring whose corners pass 0.4 mm apart touches itself (104), a
roof face along a ridge that runs exactly on an inner corner of its contour carries a spike of no
area (104), a shell whose edges no longer pair up is non-manifold (303).

:func:`check_surfaces` applies that rounding as the writer does (quantised to ``UNIT_M``, on a grid
through the origin: the file's own grid starts at the city's corner, so a vertex pair right at
the rounding's edge may fall either way) and checks what val3dity would: a ring that keeps fewer
than 3 corners is left out as the writer leaves it out (its neighbours' edges then no longer pair
up); every other ring passes no corner twice, is simple and 1 mm clear of itself in its plane,
holes lie in their exterior, every face is planar to ``PLANAR_M``, no two faces are folded onto
each other, and every edge of the shell is used once in each direction. A compile whose surfaces fail raises ``CompileError``
(``invalid_surfaces``), so the caller takes its next candidate (the parts search's step before, the
model's program, the footprint LOD1) instead of writing a solid a validator refuses.
"""
from __future__ import annotations

import math

import numpy as np
from shapely.geometry import LinearRing, Polygon

from arcpro_geo.dsl.rings import next_rows

from .errors import CompileError

#: The city files' unit (m): vertices are quantised to it, and those within one unit of a kept one
#: (on every axis) are merged into it.
UNIT_M = 1e-3
#: val3dity's default planarity tolerance (m): a face's corners within this of its plane.
PLANAR_M = 1e-2


#: Quantised vertices this close (in units of the scale, per axis) are one vertex: val3dity (and
#: other readers) snap points within 1 mm, so two distinct vertices 1 mm apart would be
#: "consecutive points the same" in a face. The first one added stands for its neighbours.
SNAP_UNITS = 1
_STEPS = range(-SNAP_UNITS, SNAP_UNITS + 1)
_NEIGHBOURS = [(a, b, c) for a in _STEPS for b in _STEPS for c in _STEPS if (a, b, c) != (0, 0, 0)]


class VertexPool:
    """Integer vertices under a transform, deduplicated: ``add(q)`` returns the position of the
    quantised point in ``vertices``; a point within ``SNAP_UNITS`` of one already added (on every
    axis) gets that one's position."""

    def __init__(self, transform: dict):
        self.translate = np.asarray(transform["translate"], dtype=np.float64)
        self.scale = np.asarray(transform["scale"], dtype=np.float64)
        self._index: dict[tuple[int, int, int], int] = {}  # every point added -> its vertex
        self._kept: dict[tuple[int, int, int], int] = {}  # the vertices written
        self.vertices: list[list[int]] = []

    def quantise(self, xyz: np.ndarray) -> np.ndarray:
        return np.rint((np.asarray(xyz, dtype=np.float64) - self.translate) / self.scale).astype(np.int64)

    def add(self, q: tuple[int, int, int]) -> int:
        i = self._index.get(q)
        if i is None:
            x, y, z = q
            i = next((j for j in (self._kept.get((x + a, y + b, z + c)) for a, b, c in _NEIGHBOURS)
                      if j is not None), None)  # only kept vertices stand for others: no chains
            if i is None:
                i = self._kept[q] = len(self.vertices)
                self.vertices.append(list(q))
            self._index[q] = i
        return i


def city_ring(ids, q: np.ndarray, pool: VertexPool) -> list[int] | None:
    """The ring ``ids`` as a city file writes it: each vertex's position in ``pool`` (``q`` its
    quantised vertices), consecutive repeats dropped; None where it keeps fewer than 3 corners
    (the writer leaves such a face out)."""
    out: list[int] = []
    for v in ids:
        k = pool.add(tuple(int(c) for c in q[v]))
        if not out or out[-1] != k:
            out.append(k)
    while len(out) > 1 and out[0] == out[-1]:
        out.pop()
    return out if len(set(out)) >= 3 else None


def _frame(p: np.ndarray):
    """(origin, unit normal, e1, e2) of the plane through points ``p`` (Newell's normal)."""
    o = p.mean(axis=0)
    d = p - o
    n = np.cross(d, np.roll(d, -1, axis=0)).sum(axis=0)
    norm = float(np.sqrt(n @ n))
    if norm == 0:
        return None
    n = n / norm
    nx, ny, nz = n
    e1 = np.array([ny, -nx, 0.0]) if abs(nz) < 0.9 else np.array([0.0, nz, -ny])  # n x z, or n x x
    e1 /= np.sqrt(e1 @ e1)
    e2 = np.array([n[1] * e1[2] - n[2] * e1[1], n[2] * e1[0] - n[0] * e1[2], n[0] * e1[1] - n[1] * e1[0]])
    return o, n, e1, e2


def clearance(ring) -> float:
    """How close the closed 2D ``ring`` ((n, 2), not repeated at its end) comes to itself: the
    least distance from a vertex to an edge of the ring that does not end at it (inf for a
    triangle). Zero where it touches itself or runs back along itself (a spike of no area)."""
    r = np.asarray(ring, dtype=float)
    n = len(r)
    if n < 4:
        return math.inf
    a, d = r, next_rows(r) - r  # edge k runs from vertex k to vertex k + 1
    rel = r[:, None, :] - a[None, :, :]  # (vertex, edge, xy)
    t = np.clip((rel * d[None]).sum(-1) / np.maximum((d * d).sum(-1), 1e-24)[None], 0.0, 1.0)
    dist = np.hypot(*np.moveaxis(rel - t[..., None] * d[None], -1, 0))
    k = np.arange(n)
    dist[k, k] = np.inf  # the edge that starts at the vertex
    dist[k, (k - 1) % n] = np.inf  # and the one that ends there
    return float(dist.min())


def pinched(ring, tol: float) -> bool:
    """Whether some vertex of the closed 2D ``ring`` lies within ``tol`` of an edge of the ring
    that does not end at it (see :func:`clearance`): the ring touches, or all but touches, itself."""
    return clearance(ring) < tol


def _in_frame(rings, o, e1, e2):
    """(exterior, holes) of 3D ``rings`` in the 2D frame (o, e1, e2)."""
    flat = [np.column_stack([(p - o) @ e1, (p - o) @ e2]) for p in rings]
    return flat[0], flat[1:]


def surface_problems(vertices: np.ndarray, surfaces, unit: float = UNIT_M) -> list[str]:
    """What a validator would refuse in ``surfaces`` (rings of indices into ``vertices``) once a
    city file has quantised them to ``unit`` (:class:`VertexPool` on a grid through the origin);
    empty when nothing."""
    snap = unit
    v = np.asarray(vertices, dtype=np.float64)
    if not len(v):
        return ["no vertices"]
    pool = VertexPool({"scale": [unit] * 3, "translate": [0.0, 0.0, 0.0]})
    q = pool.quantise(v)
    first: dict[int, int] = {}  # the pool's vertex -> the first of ours it stands for

    def _ring(ring):
        r = city_ring(ring, q, pool)
        for k in ring:
            first.setdefault(pool.add(tuple(int(c) for c in q[k])), k)
        return None if r is None else [first[c] for c in r]

    problems: list[str] = []
    edges: dict[tuple[int, int], int] = {}
    planes = []  # (surface, unit normal, offset, origin, e1, e2, ring points) of the checked faces
    for si, s in enumerate(surfaces):
        ext = _ring(s.exterior)
        if ext is None:
            continue  # left out of the file: its edges are missing from the shell, checked below
        rings = [ext] + [r for r in (_ring(h) for h in s.holes) if r is not None]
        twice = [ri for ri, r in enumerate(rings) if len(set(r)) != len(r)]
        if twice:
            problems.append(f"surface {si}: a ring passes a corner twice")
        for r in rings:
            for a, b in zip(r, r[1:] + r[:1]):
                edges[(a, b)] = edges.get((a, b), 0) + 1
        if twice:
            continue
        frame = _frame(v[rings[0]])
        if frame is None:
            problems.append(f"surface {si}: no area")
            continue
        o, n, e1, e2 = frame
        pts = [v[r] for r in rings]
        off = max(float(np.abs((p - o) @ n).max()) for p in pts)
        if off > PLANAR_M:
            problems.append(f"surface {si}: {off * 1000:.1f} mm off its plane")
            continue
        flat = [np.column_stack([(p - o) @ e1, (p - o) @ e2]) for p in pts]
        if not all(LinearRing(f).is_simple and not pinched(f, snap) for f in flat):
            problems.append(f"surface {si}: a ring crosses or runs back along itself")
            continue
        face = Polygon(flat[0], flat[1:])
        if len(flat) > 1 and not face.is_valid:
            problems.append(f"surface {si}: a hole is not inside its face")
            continue
        planes.append((si, n, float(n @ o), o, e1, e2, pts))
    # two faces in one plane, facing opposite ways over a common area: a fold of no thickness
    # (closed and manifold, but no valid solid: val3dity 303/306)
    for i, (si, ni, di, oi, e1, e2, _) in enumerate(planes):
        for sj, nj, dj, _, _, _, pj in planes[i + 1:]:
            if ni @ nj > -1 + 1e-6 or abs(di + dj) > snap:
                continue
            a = Polygon(*_in_frame(planes[i][6], oi, e1, e2))
            b = Polygon(*_in_frame(pj, oi, e1, e2))
            overlap = a.buffer(0).intersection(b.buffer(0)).area
            if overlap > snap * snap:
                problems.append(f"surfaces {si} and {sj} fold onto each other over {overlap:.3f} m2")
    for (a, b), count in edges.items():
        if count != 1 or edges.get((b, a), 0) != 1:
            problems.append(f"edge {a}-{b}: used {count} time(s) this way and {edges.get((b, a), 0)} the other")
            break
    return problems


def check_surfaces(vertices: np.ndarray, surfaces, unit: float = UNIT_M) -> None:
    """Raise ``CompileError`` (``invalid_surfaces``) where :func:`surface_problems` finds any."""
    problems = surface_problems(vertices, surfaces, unit)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise CompileError("invalid_surfaces", f"once rounded to millimetres, {problems[0]}{more}")
