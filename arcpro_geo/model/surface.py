"""Dense samples of a program's exposed surface, and the distances built on them.

Used for best-of-K scoring (two-sided fit between the input points and a candidate) and the test
data generator; the Hausdorff distance between two programs is the metrics one, on their compiled
solids (:func:`hausdorff`). No mesh
boolean is needed: each prism contributes its walls and roof (the roots' floors optionally), and
samples that fall inside another prism (the part of a roof under a child, a wall buried in a
neighbour) are rejected, which leaves exactly the union's outer surface.
"""
from __future__ import annotations

import mapbox_earcut as earcut
import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import Polygon

from arcpro_geo.dsl import Program


def _prisms(program: Program):
    base = program.base_z()
    return [(np.asarray(l.contour, dtype=np.float64), base[l.name], base[l.name] + l.h) for l in program.layers]


def _triangles(contour: np.ndarray) -> np.ndarray:
    idx = np.asarray(earcut.triangulate_float64(contour, np.array([len(contour)], dtype=np.uint32)), dtype=np.int64)
    return contour[idx.reshape(-1, 3)]                                     # (T, 3, 2)


def _faces(program: Program, include_floor: bool):
    """Flat list of sampleable pieces: ('tri', (3,3) xyz) for roofs/floors, ('quad', origin, u, v)."""
    tris, quads = [], []
    for c, z0, z1 in _prisms(program):
        t = _triangles(c)
        if len(t):
            tris.append(np.concatenate([t, np.full(t.shape[:2] + (1,), z1)], -1))
            if include_floor:
                tris.append(np.concatenate([t, np.full(t.shape[:2] + (1,), z0)], -1))
        a, b = c, np.roll(c, -1, axis=0)
        o = np.column_stack([a, np.full(len(a), z0)])
        u = np.column_stack([b - a, np.zeros(len(a))])
        v = np.tile([0.0, 0.0, z1 - z0], (len(a), 1))
        quads.append(np.stack([o, u, v], 1))
    tris = np.concatenate(tris) if tris else np.zeros((0, 3, 3))
    quads = np.concatenate(quads) if quads else np.zeros((0, 3, 3))
    return tris, quads


def _hidden(program: Program, pts: np.ndarray, eps: float) -> np.ndarray:
    """Points strictly inside some prism (so not on the union's outer surface)."""
    hidden = np.zeros(len(pts), dtype=bool)
    for c, z0, z1 in _prisms(program):
        poly = Polygon(c)
        if not poly.is_valid or poly.area <= 0:
            continue
        inner = poly.buffer(-eps, join_style="mitre")
        zin = (pts[:, 2] > z0 - eps) & (pts[:, 2] < z1 - eps)
        cand = zin & ~hidden
        if cand.any() and not inner.is_empty:
            hidden[cand] = shapely.contains_xy(inner, pts[cand, 0], pts[cand, 1])
    return hidden


def sample_surface(program: Program, n: int, rng: np.random.Generator, include_floor: bool = False) -> np.ndarray:
    """(n, 3) points uniformly distributed on the program's exposed surface (walls, roofs)."""
    tris, quads = _faces(program, include_floor)
    ta = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    qa = np.linalg.norm(quads[:, 1], axis=1) * np.linalg.norm(quads[:, 2], axis=1)
    area = np.concatenate([ta, qa])
    if area.sum() <= 0:
        return np.zeros((0, 3))
    extent = max(float(np.ptp(np.concatenate([tris.reshape(-1, 3), quads[:, 0]]), axis=0).max()), 1e-9)
    out, have = [], 0
    for _ in range(8):
        m = max(2 * (n - have), 64)
        f = rng.choice(len(area), m, p=area / area.sum())
        r1, r2 = rng.random(m), rng.random(m)
        is_tri = f < len(ta)
        pts = np.empty((m, 3))
        if is_tri.any():
            t = tris[f[is_tri]]
            s1, s2 = r1[is_tri], r2[is_tri]
            flip = s1 + s2 > 1
            s1, s2 = np.where(flip, 1 - s1, s1), np.where(flip, 1 - s2, s2)
            pts[is_tri] = t[:, 0] + s1[:, None] * (t[:, 1] - t[:, 0]) + s2[:, None] * (t[:, 2] - t[:, 0])
        if (~is_tri).any():
            q = quads[f[~is_tri] - len(ta)]
            pts[~is_tri] = q[:, 0] + r1[~is_tri, None] * q[:, 1] + r2[~is_tri, None] * q[:, 2]
        pts = pts[~_hidden(program, pts, 1e-6 * extent)]
        out.append(pts)
        have += len(pts)
        if have >= n:
            break
    return np.concatenate(out)[:n]


def distance_to_surface(program: Program, pts: np.ndarray) -> np.ndarray:
    """Exact distance of each point to the program's walls (segment x [z0, z1]) and roofs (the
    roof plane where the point lies over the contour): (N,). Computed analytically, so it has no
    sampling floor (a sample-to-sample distance of 2,000 samples is ~0.05 of the unit cube)."""
    pts = np.asarray(pts, dtype=np.float64)
    best = np.full(len(pts), np.inf)
    pxy, pz = pts[:, :2], pts[:, 2]
    for c, z0, z1 in _prisms(program):
        a, b = c, np.roll(c, -1, axis=0)
        d = b - a
        t = np.clip(((pxy[:, None] - a[None]) * d[None]).sum(-1) / np.maximum((d * d).sum(-1), 1e-18)[None], 0, 1)
        dxy = np.linalg.norm(pxy[:, None] - (a[None] + t[..., None] * d[None]), axis=-1).min(1)
        dz = np.maximum(z0 - pz, 0) + np.maximum(pz - z1, 0)
        best = np.minimum(best, np.sqrt(dxy ** 2 + dz ** 2))
        poly = Polygon(c)
        if poly.is_valid and poly.area > 0:
            inside = shapely.contains_xy(poly, pxy[:, 0], pxy[:, 1])
            best[inside] = np.minimum(best[inside], np.abs(pz[inside] - z1))
    return best


def hausdorff(a: Program, b: Program, n: int = 2000, seed: int = 0) -> float:
    """Symmetric Hausdorff distance between the two programs' compiled solids, in the programs'
    units: a thin call to :func:`arcpro_geo.metrics.hausdorff` (the one implementation, ``n``
    samples per surface), so validation and the benchmarks measure alike. ``inf`` when either
    program does not compile (there is no surface to measure)."""
    from arcpro_geo.compiler import CompileError, compile_program
    from arcpro_geo.metrics import hausdorff as mesh_hausdorff

    try:
        ma, mb = compile_program(a).to_trimesh(), compile_program(b).to_trimesh()
    except CompileError:
        return float("inf")
    return mesh_hausdorff(ma, mb, samples=n, seed=seed)


def fit_error(program: Program, points: np.ndarray, n: int = 1000, seed: int = 0, tree: cKDTree | None = None) -> float:
    """Two-sided fit: mean (exact) distance of the points to the program surface plus mean
    distance of surface samples to their nearest point (both directions matter: a box around everything explains
    every point but leaves surface far from any point)."""
    surf = sample_surface(program, n, np.random.default_rng(seed))
    if len(surf) == 0:
        return float("inf")
    tree = tree or cKDTree(points)
    return float(distance_to_surface(program, points).mean() + tree.query(surf)[0].mean())
