"""Learning-free roof candidates: one roof primitive on a known outline, fitted to the points.

Where the outline of a building is known (its footprint), a single layer standing on it with a
roof primitive is a cheap and strong candidate: for a given roof type and orientation the roof
surface is ``z = eave + rise * f(x, y)`` with a unit shape ``f`` in [0, 1] that depends only on
the outline, so eave height and rise follow from a linear least-squares fit to the points'
heights. The fit is trimmed (a few rounds that drop the worst residuals: chimneys, trees,
neighbours' overhangs) and every candidate is ranked by the trimmed RMSE of its height residuals.

The unit shapes are those of the compiler's constructions (docs/compiler.md), with edge ``k`` the
contour edge from vertex k to k+1 and ``d_k(p)`` the distance of ``p`` from that edge's line
(positive inside a counter-clockwise contour):

* ``flat``: ``f = 0``;
* ``shed`` on edge k: with ``[a, b]`` the range of ``d_k`` over the contour's vertices,
  ``f = (d_k - a) / (b - a)`` (zero on edge k's line whenever edge k lies on the convex hull, one
  at the farthest vertex);
* ``gable`` along edge k: ``f = 1 - |d_k - m| / (m - a)`` with ``m = (a + b) / 2`` (the ridge
  parallel to edge k, halfway across the contour);
* ``hip`` (convex contours): ``f = min_i d_i / r`` with ``r`` the largest ``min_i d_i`` inside the
  contour (equal slopes from every eave, the top at the rise);
* ``pyramid`` (convex contours): the cone from the contour to the apex above its area centroid,
  ``f = 1 - t`` where ``p = apex + t (q - apex)`` for ``q`` on the contour.

Everything is in the building's local frame (metres, z above the ground at 0).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arcpro_geo.dsl import Layer, Program, Roof

#: Trimming: rounds of refitting, each on the points whose residual is within this quantile.
TRIM_ROUNDS = 3
TRIM_KEEP = 0.9
#: A fitted rise below this (m) is no roof pitch: the candidate is dropped in favour of flat.
MIN_RISE_M = 0.3
MIN_EAVE_M = 1.0
#: Edges within this angle (degrees) of an axis of the outline's minimum rectangle orient roofs.
AXIS_TOL_DEG = 12.0


@dataclass(frozen=True)
class RoofFit:
    program: Program
    rmse_m: float  # trimmed RMSE of the height residuals
    kind: str  # "flat", "shed@3", "gable@0", ...


def _edge_frames(contour: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per edge: start points (E, 2), unit directions (E, 2), inward unit normals (E, 2)."""
    a = contour
    b = np.roll(contour, -1, axis=0)
    d = b - a
    length = np.linalg.norm(d, axis=1, keepdims=True)
    u = d / np.maximum(length, 1e-12)
    n = np.column_stack([-u[:, 1], u[:, 0]])  # left normal: inward for a CCW ring
    return a, u, n


def edge_distances(contour, xy: np.ndarray) -> np.ndarray:
    """(N, E) distances of the points from each edge's line, positive inside a CCW contour."""
    c = np.asarray(contour, dtype=np.float64)
    a, _, n = _edge_frames(c)
    return np.einsum("pek,ek->pe", np.asarray(xy, dtype=np.float64)[:, None, :] - a[None], n)


def is_convex(contour) -> bool:
    c = np.asarray(contour, dtype=np.float64)
    d = np.roll(c, -1, axis=0) - c
    cross = d[:, 0] * np.roll(d, -1, axis=0)[:, 1] - d[:, 1] * np.roll(d, -1, axis=0)[:, 0]
    return bool((cross >= -1e-9 * np.abs(cross).max()).all())


def unit_shape(contour, roof_type: str, edge: int, xy: np.ndarray) -> np.ndarray:
    """``f(x, y)`` in [0, 1] of the roof type on the contour (see the module docstring)."""
    c = np.asarray(contour, dtype=np.float64)
    if roof_type == "flat":
        return np.zeros(len(xy))
    if roof_type in ("shed", "gable"):
        return np.clip(unbounded_shape(c, roof_type, edge, xy), 0.0, 1.0)
    if roof_type == "hip":
        d = edge_distances(c, xy).min(axis=1)
        r = inradius(c)
        return np.clip(d / max(r, 1e-12), 0.0, 1.0)
    if roof_type == "pyramid":
        return np.clip(unbounded_shape(c, roof_type, edge, xy), 0.0, 1.0)
    raise ValueError(f"unknown roof type {roof_type!r}")


def unbounded_shape(contour, roof_type: str, edge: int, xy: np.ndarray) -> np.ndarray:
    """The same roof planes continued beyond the contour (an overhang: values below 0 outside the
    eaves); inside the contour it equals :func:`unit_shape`."""
    from shapely.geometry import Polygon

    c = np.asarray(contour, dtype=np.float64)
    if roof_type == "flat":
        return np.zeros(len(xy))
    if roof_type in ("shed", "gable"):
        dk = edge_distances(c, xy)[:, edge]
        dv = edge_distances(c, c)[:, edge]
        a, b = float(dv.min()), float(dv.max())
        if b - a <= 0:
            return np.zeros(len(xy))
        if roof_type == "shed":
            return (dk - a) / (b - a)
        m = 0.5 * (a + b)
        return 1.0 - np.abs(dk - m) / (m - a)
    if roof_type == "hip":
        return edge_distances(c, xy).min(axis=1) / max(inradius(c), 1e-12)
    if roof_type == "pyramid":
        apex = np.asarray(Polygon(c).centroid.coords[0])
        a, _, n = _edge_frames(c)
        # distance of the apex from each edge line; for p, t = max_i (d_i(apex) - d_i(p)) / d_i(apex)
        da = np.einsum("ek,ek->e", apex[None] - a, n)
        dp = edge_distances(c, xy)
        return 1.0 - ((da[None] - dp) / np.maximum(da[None], 1e-12)).max(axis=1)
    raise ValueError(f"unknown roof type {roof_type!r}")


def inradius(contour) -> float:
    """max over the (convex) contour of the smallest distance to an edge line (a small LP, solved
    by scipy's HiGHS: maximise r subject to n_i . p - n_i . a_i >= r)."""
    from scipy.optimize import linprog

    c = np.asarray(contour, dtype=np.float64)
    a, _, n = _edge_frames(c)
    # variables (x, y, r): minimise -r; constraints -n_i . p + r <= -n_i . a_i
    A = np.column_stack([-n, np.ones(len(n))])
    b = -np.einsum("ek,ek->e", n, a)
    res = linprog([0, 0, -1], A_ub=A, b_ub=b, bounds=[(None, None), (None, None), (0, None)], method="highs")
    return float(res.x[2]) if res.success else 0.0


def orienting_edges(contour) -> list[int]:
    """Edge indices that orient roofs: the longest edge along each direction of the outline's
    two main axes (the minimum-area rectangle's), and the longest antiparallel one (for sheds)."""
    from shapely.geometry import Polygon

    c = np.asarray(contour, dtype=np.float64)
    rect = np.asarray(Polygon(c).minimum_rotated_rectangle.exterior.coords)[:4]
    ax = rect[1] - rect[0]
    base = math.atan2(ax[1], ax[0])
    a, u, _ = _edge_frames(c)
    length = np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)
    ang = np.arctan2(u[:, 1], u[:, 0])
    out = []
    for k in range(4):  # the four directions base + k * 90 degrees
        target = base + k * math.pi / 2
        diff = np.abs((ang - target + math.pi) % (2 * math.pi) - math.pi)
        ok = np.nonzero(diff <= math.radians(AXIS_TOL_DEG))[0]
        if len(ok):
            out.append(int(ok[np.argmax(length[ok])]))
    return sorted(set(out))


def _trimmed_lsq(z: np.ndarray, f: np.ndarray) -> tuple[float, float, float]:
    """(eave, rise, trimmed rmse) of ``z ~ eave + rise * f``, refitted on the best residuals."""
    keep = np.ones(len(z), dtype=bool)
    pitched = np.ptp(f) > 1e-9
    for _ in range(TRIM_ROUNDS + 1):
        if pitched:
            A = np.column_stack([np.ones(keep.sum()), f[keep]])
            (e, r), *_ = np.linalg.lstsq(A, z[keep], rcond=None)
        else:
            e, r = float(np.median(z[keep])), 0.0
        res = np.abs(z - (e + r * f))
        keep = res <= np.quantile(res, TRIM_KEEP)
    return float(e), float(r), float(np.sqrt(np.mean(res[keep] ** 2)))


def fit_roofs(outline, pts_local: np.ndarray, name: str = "L1") -> list[RoofFit]:
    """Every usable single-layer roof candidate on ``outline``, best (lowest trimmed RMSE) first."""
    c = np.asarray(outline, dtype=np.float64)
    pts = np.asarray(pts_local, dtype=np.float64)
    if len(pts) < 3 or len(c) < 3:
        return []
    xy, z = pts[:, :2], pts[:, 2]
    kinds: list[tuple[str, int]] = [("flat", 0)]
    edges = orienting_edges(c)
    kinds += [("shed", k) for k in edges] + [("gable", k) for k in edges]
    if is_convex(c):
        kinds += [("hip", 0), ("pyramid", 0)]
    out = []
    for roof_type, k in kinds:
        f = unit_shape(c, roof_type, k, xy)
        e, r, rmse = _trimmed_lsq(z, f)
        if e < MIN_EAVE_M or not np.isfinite(rmse):
            continue
        if roof_type != "flat" and r < MIN_RISE_M:
            continue
        roof = None if roof_type == "flat" else Roof(roof_type, r, k if roof_type in ("shed", "gable") else 0)
        layer = Layer(name, None, e, tuple((float(x), float(y)) for x, y in c), roof)
        label = roof_type if roof_type in ("flat", "hip", "pyramid") else f"{roof_type}@{k}"
        out.append(RoofFit(Program(0.0, (layer,)), rmse, label))
    return sorted(out, key=lambda f: f.rmse_m)
