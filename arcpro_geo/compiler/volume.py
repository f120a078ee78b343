"""The exact volume of a program with pitched roofs, independent of the boolean kernel.

The volume is the integral over z of the area of the horizontal cross-section, the shapely union
of every layer's section at that height (its contour below the eaves, the part of it where the
roof is higher above). Between two consecutive *events* the sections' vertices move linearly in z
and keep their topology, so the area is a quadratic in z and Simpson's rule integrates it exactly.
Events are every height where that can change: the layers' levels, the roofs' vertex heights,
the heights where an edge of one layer's solid (a roof edge or a vertical corner) passes through
a face of another (a roof plane or a wall), and those where faces of three solids meet in a point
(two sections' crossing entering a third). Extra events cost time, never accuracy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from arcpro_geo.dsl import Program
from arcpro_geo.dsl.rings import next_rows

from .merge import _UnionFind
from .roofs import RoofShape, iso_section, roof_shape

#: Precision grid (m, local frame) of the planar unions. GEOS's floating overlay can lose a whole
#: polygon where two sections touch along nearly collinear edges (a Delft terrace: 28 m3 of 568
#: vanished); snap-rounding to a fixed grid is robust, and 1e-9 m changes no area measurably.
GRID_M = 1e-9


@dataclass(frozen=True)
class _Solid:
    contour: np.ndarray  # local xy
    poly: Polygon
    base: float
    eave: float
    top: float
    shape: RoofShape | None
    points: np.ndarray  # 2D points whose vertical edges bound the solid (contour + roof points)
    edges: np.ndarray  # (E, 2, 3) roof edges in 3D (empty for a flat layer)


def _solids(program: Program) -> list[_Solid]:
    x0, y0 = program.layers[0].contour[0]
    base = program.base_z()
    out = []
    for layer in program.layers:
        c = np.asarray(layer.contour, dtype=np.float64) - (x0, y0)
        b = base[layer.name] - program.ground_z
        e = b + float(layer.h)
        if layer.pitched:
            shape = roof_shape(c, layer.roof)
            z = e + shape.height
            edges = []
            for _, ring in shape.regions:
                ids = np.asarray(ring)
                nxt = next_rows(ids)
                edges.append(np.stack([np.column_stack([shape.points[ids], z[ids]]),
                                       np.column_stack([shape.points[nxt], z[nxt]])], axis=1))
            out.append(_Solid(c, Polygon(c), b, e, e + float(layer.roof.rise), shape, shape.points, np.concatenate(edges)))
        else:
            out.append(_Solid(c, Polygon(c), b, e, e, None, c, np.zeros((0, 2, 3))))
    return out


def _events(solids: list[_Solid]) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return _events_raw(solids)


def _events_raw(solids: list[_Solid]) -> np.ndarray:
    ev = []
    for s in solids:
        ev += [s.base, s.eave, s.top]
        if s.shape is not None:
            ev.extend((s.eave + s.shape.height).tolist())
    box = np.array([[*s.contour.min(axis=0), s.base, *s.contour.max(axis=0), s.top] for s in solids])
    overlap = np.all(box[None, :, :3] <= box[:, None, 3:], axis=2) & np.all(box[:, None, :3] <= box[None, :, 3:], axis=2)
    ev.extend(_triple_events(solids, overlap))
    for i, a in enumerate(solids):
        for j, b in enumerate(solids):
            if i == j or (a.shape is None and b.shape is None) or not overlap[i, j]:
                continue
            if b.shape is not None:  # a's vertical edges and roof edges through b's roof planes
                pl = b.shape.planes
                ev.extend((b.eave + a.points @ pl[:, :2].T + pl[:, 2]).ravel().tolist())
                if len(a.edges):
                    p, q = a.edges[:, 0], a.edges[:, 1]
                    zb_p = b.eave + p[:, :2] @ pl[:, :2].T + pl[:, 2]
                    zb_q = b.eave + q[:, :2] @ pl[:, :2].T + pl[:, 2]
                    den = (q[:, 2:3] - p[:, 2:3]) - (zb_q - zb_p)
                    with np.errstate(divide="ignore", invalid="ignore"):
                        t = (zb_p - p[:, 2:3]) / den
                    ok = np.isfinite(t) & (t >= 0) & (t <= 1)
                    ev.extend((p[:, 2:3] + t * (q[:, 2:3] - p[:, 2:3]))[ok].tolist())
            if len(a.edges):  # a's roof edges through b's walls
                p, q = a.edges[:, 0], a.edges[:, 1]
                w0 = b.contour
                w1 = next_rows(b.contour)
                d = (q - p)[:, None, :2]
                e = (w1 - w0)[None]
                r = w0[None] - p[:, None, :2]
                den = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = (r[..., 0] * e[..., 1] - r[..., 1] * e[..., 0]) / den
                    s = (r[..., 0] * d[..., 1] - r[..., 1] * d[..., 0]) / den
                ok = np.isfinite(t) & (t >= 0) & (t <= 1) & (s >= 0) & (s <= 1)
                zt = p[:, None, 2] + t * (q - p)[:, None, 2]
                ev.extend(zt[ok].tolist())
    return np.asarray(ev, dtype=np.float64)


def _planes(s: _Solid) -> np.ndarray:
    """(K, 4) planes ``n . X = d`` of a solid's walls and roof faces (3D, local frame)."""
    c, q = s.contour, next_rows(s.contour)
    d = q - c
    walls = np.column_stack([d[:, 1], -d[:, 0], np.zeros(len(c)), d[:, 1] * c[:, 0] - d[:, 0] * c[:, 1]])
    if s.shape is None:
        return walls
    pl = s.shape.planes  # z = eave + a x + b y + c
    roofs = np.column_stack([-pl[:, 0], -pl[:, 1], np.ones(len(pl)), s.eave + pl[:, 2]])
    return np.concatenate([walls, roofs])


def _triple_events(solids: list[_Solid], overlap: np.ndarray) -> list[float]:
    """Heights where faces of three different, mutually overlapping solids meet in a point (where
    the crossing of two sections' edges passes into or out of a third section)."""
    ev: list[float] = []
    n = len(solids)
    planes = [_planes(s) for s in solids]
    for i in range(n):
        for j in range(i + 1, n):
            if not overlap[i, j]:
                continue
            for k in range(j + 1, n):
                if not (overlap[i, k] and overlap[j, k]):
                    continue
                if all(solids[m].shape is None for m in (i, j, k)):
                    continue  # three sets of vertical walls meet in vertical lines only
                a, b, c = planes[i], planes[j], planes[k]
                A = np.stack(np.broadcast_arrays(a[:, None, None, :3], b[None, :, None, :3], c[None, None, :, :3]), axis=-2)
                rhs = np.stack(np.broadcast_arrays(a[:, None, None, 3], b[None, :, None, 3], c[None, None, :, 3]), axis=-1)
                A, rhs = A.reshape(-1, 3, 3), rhs.reshape(-1, 3)
                det = np.linalg.det(A)
                ok = np.abs(det) > 1e-12 * np.abs(A).max(axis=(1, 2)) ** 3
                if ok.any():
                    ev.extend(np.linalg.solve(A[ok], rhs[ok][..., None])[:, 2, 0].tolist())
    return ev


def _area(solids: list[_Solid], active: list[int], z: float) -> float:
    parts = []
    for k in active:
        s = solids[k]
        parts.append(s.poly if z <= s.eave or s.shape is None else iso_section(s.contour, s.shape, z - s.eave))
    parts = [p for p in parts if not p.is_empty]
    if not parts:
        return 0.0
    return float(parts[0].area if len(parts) == 1 else shapely.union_all(parts, grid_size=GRID_M).area)


def _plan_groups(solids: list[_Solid]) -> list[list[int]]:
    """Solids joined where their outlines' interiors overlap (GEOS's exact predicates: sharing a
    wall or a corner is not overlapping); solids of different groups have disjoint plans, so
    their union's volume is the sum of the groups' volumes."""
    n = len(solids)
    uf = _UnionFind(n)
    lo = np.array([s.contour.min(axis=0) for s in solids])
    hi = np.array([s.contour.max(axis=0) for s in solids])
    for i in range(n):
        for j in range(i + 1, n):
            if uf.find(i) == uf.find(j) or (lo[i] > hi[j]).any() or (lo[j] > hi[i]).any():
                continue
            a, b = solids[i].poly, solids[j].poly
            if a.intersects(b) and not a.touches(b):
                uf.union(i, j)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(uf.find(i), []).append(i)
    return list(groups.values())


def roofed_volume(program: Program) -> float:
    """Exact volume of the union of the layers' solids, roofs included: the sum over groups of
    solids whose plans overlap (:func:`_plan_groups`; the parts of a terrace stand side by side,
    so each is integrated alone, with its own events and no unions)."""
    solids = _solids(program)
    return sum(_union_volume([solids[i] for i in g]) for g in _plan_groups(solids))


def _union_volume(solids: list[_Solid]) -> float:
    lo = min(s.base for s in solids)
    hi = max(s.top for s in solids)
    scale = max(hi - lo, max(float(np.ptp(s.contour, axis=0).max()) for s in solids), 1e-9)
    ev = _events(solids)
    ev = np.unique(ev[(ev >= lo) & (ev <= hi)])
    keep = np.concatenate([[True], np.diff(ev) > 1e-10 * scale])
    ev = ev[keep]
    total = 0.0
    for z0, z1 in zip(ev[:-1], ev[1:]):
        zm = 0.5 * (z0 + z1)
        active = [k for k, s in enumerate(solids) if s.base < zm < s.top]
        if not active:
            continue
        sloped = any(solids[k].shape is not None and zm > solids[k].eave for k in active)
        if not sloped:
            total += _area(solids, active, zm) * (z1 - z0)
            continue
        f0, fm, f1 = (_area(solids, active, z) for z in (z0, zm, z1))
        total += (z1 - z0) * (f0 + 4.0 * fm + f1) / 6.0
    return total
