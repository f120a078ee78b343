"""The unit shapes of the roof primitives, over a layer's contour (no mesh).

Each roof type's surface is ``z = eave + rise * f(x, y)``, with ``d_k(p)`` the distance of ``p``
from the line of contour edge k (positive inside a counter-clockwise contour) and ``[a, b]`` the
range of ``d_k`` over the contour's vertices; these are the compiler's constructions
(docs/compiler.md):

* shed on edge k: ``f = (d_k - a) / (b - a)``;
* gable along edge k: ``f = 1 - |d_k - m| / (m - a)``, ``m = (a + b) / 2``;
* hip (convex contours): ``f = min_i d_i / r``, ``r`` the contour's inradius;
* pyramid (convex contours): ``f = min_i d_i / d_i(c)``, ``c`` the area centroid (the apex above it).

:func:`unbounded_shape` continues the same planes beyond the contour (an overhang: values below 0
outside the eaves); :func:`unit_shape` is that clipped to [0, 1]. The roof attributes, the roof
fit and the airborne scan simulation all read the shapes from here.
"""
from __future__ import annotations

from functools import lru_cache
from itertools import combinations

import numpy as np

from .rings import next_rows


def edge_frames(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge start points (E, 2) and inward unit normals (E, 2) of a CCW contour."""
    c = np.asarray(c, dtype=np.float64)
    d = next_rows(c) - c  # the next vertex minus this one
    u = d / np.maximum(np.sqrt((d * d).sum(axis=1, keepdims=True)), 1e-300)
    return c, np.column_stack([-u[:, 1], u[:, 0]])


def edge_distances(contour, xy: np.ndarray) -> np.ndarray:
    """(N, E) distances of the points from each edge's line, positive inside a CCW contour."""
    a, n = edge_frames(contour)
    return np.einsum("pek,ek->pe", np.asarray(xy, dtype=np.float64)[:, None, :] - a[None], n)


def area_centroid(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    x, y = c[:, 0], c[:, 1]
    x1, y1 = next_rows(x), next_rows(y)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2
    if abs(area) < 1e-300:
        return c.mean(axis=0)
    return np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6 * area)


@lru_cache(maxsize=32)
def _triples(n: int) -> np.ndarray:
    """(T, 3) every triple of ``range(n)`` in ``itertools.combinations`` order."""
    tri = np.array(list(combinations(range(n), 3)), dtype=np.int64).reshape(-1, 3)
    tri.setflags(write=False)
    return tri


def inradius(contour) -> float:
    """Largest ``min_i d_i`` over a convex contour: the optimum sits where three edge lines are
    equally far, so small contours solve every triple at once (a 3x3 system each) and keep the
    largest feasible radius; larger ones ask scipy's HiGHS."""
    c = np.asarray(contour, dtype=np.float64)
    a, n = edge_frames(c)
    E = len(c)
    if E <= 24:
        tri = _triples(E)
        off = np.einsum("ek,ek->e", n, a)  # d_i(p) = n_i . p - off_i
        A = np.concatenate([n[tri], -np.ones(tri.shape + (1,))], axis=2)  # (T, 3, 3)
        ok = np.abs(np.linalg.det(A)) > 1e-12
        if ok.any():
            sol = np.linalg.solve(A[ok], off[tri][ok][..., None])[..., 0]  # (T', 3): x, y, r
            d = sol[:, :2] @ n.T - off[None]
            feasible = (d >= sol[:, 2:3] - 1e-9 * max(float(np.ptp(c, axis=0).max()), 1e-300)).all(axis=1)
            r = sol[feasible, 2]
            r = r[r >= 0]
            if len(r):
                return float(r.max())
    from scipy.optimize import linprog

    res = linprog([0, 0, -1], A_ub=np.column_stack([-n, np.ones(len(n))]), b_ub=-np.einsum("ek,ek->e", n, a),
                  bounds=[(None, None), (None, None), (0, None)], method="highs")
    return float(res.x[2]) if res.success else 0.0


def shape_from_distances(c: np.ndarray, roof_type: str, edge: int, D: np.ndarray, DV: np.ndarray,
                         inr: float | None = None, dc: np.ndarray | None = None) -> np.ndarray:
    """:func:`unbounded_shape` from precomputed distances ``D = edge_distances(c, xy)`` and
    ``DV = edge_distances(c, c)`` (several kinds on the same points share them); a hip's
    ``inr = inradius(c)`` and a pyramid's ``dc = centroid_distances(c)`` may be passed as well."""
    if roof_type == "flat":
        return np.zeros(len(D))
    if roof_type in ("shed", "gable"):
        a, b = float(DV[:, edge].min()), float(DV[:, edge].max())
        if b - a <= 0:
            return np.zeros(len(D))
        if roof_type == "shed":
            return (D[:, edge] - a) / (b - a)
        m = 0.5 * (a + b)
        return 1.0 - np.abs(D[:, edge] - m) / (m - a)
    if roof_type == "hip":
        return D.min(axis=1) / max(inradius(c) if inr is None else inr, 1e-12)
    if roof_type == "pyramid":
        dc = centroid_distances(c) if dc is None else dc
        return (D / np.maximum(dc[None], 1e-12)).min(axis=1)
    raise ValueError(f"unknown roof type {roof_type!r}")


def centroid_distances(c: np.ndarray) -> np.ndarray:
    """(E,) distances of the contour's area centroid (a pyramid's apex) from each edge's line."""
    return edge_distances(c, area_centroid(c)[None])[0]


def roof_run(c: np.ndarray, roof_type: str, edge: int, DV: np.ndarray | None = None,
             inr: float | None = None, dc: np.ndarray | None = None) -> float:
    """The horizontal distance over which the unit shape rises from 0 to 1 (``rise / run`` is the
    roof's slope): the depth across edge k for a shed, half of it for a gable, the inradius for a
    hip, the area centroid's distance from the nearest edge for a pyramid; inf for flat.
    ``DV = edge_distances(c, c)``, ``inr = inradius(c)`` and ``dc = centroid_distances(c)`` may be
    passed when they are at hand."""
    c = np.asarray(c, dtype=np.float64)
    if roof_type == "flat":
        return float("inf")
    if roof_type in ("shed", "gable"):
        DV = edge_distances(c, c) if DV is None else DV
        depth = float(DV[:, edge].max() - DV[:, edge].min())
        return depth if roof_type == "shed" else depth / 2
    if roof_type == "hip":
        return inradius(c) if inr is None else float(inr)
    if roof_type == "pyramid":
        return float((centroid_distances(c) if dc is None else dc).min())
    raise ValueError(f"unknown roof type {roof_type!r}")


def unbounded_shape(contour, roof_type: str, edge: int, xy: np.ndarray) -> np.ndarray:
    """The roof planes of ``roof_type`` on ``contour`` at ``xy``, continued beyond the contour."""
    c = np.asarray(contour, dtype=np.float64)
    return shape_from_distances(c, roof_type, edge, edge_distances(c, xy), edge_distances(c, c))


def unit_shape(contour, roof_type: str, edge: int, xy: np.ndarray) -> np.ndarray:
    """``f(x, y)`` in [0, 1] of the roof type on the contour (see the module docstring)."""
    return np.clip(unbounded_shape(contour, roof_type, edge, xy), 0.0, 1.0)
