"""Learning-free roof candidates: one roof primitive on a known outline, fitted to the points.

Where the outline of a building is known (its footprint), a single layer standing on it with a
roof primitive is a cheap and strong candidate: for a given roof type and orientation the roof
surface is ``z = eave + rise * f(x, y)`` with a unit shape ``f`` in [0, 1] that depends only on
the outline, so eave height and rise follow from a linear least-squares fit to the points'
heights. The fit is trimmed (a few rounds that drop the worst residuals: chimneys, trees,
neighbours' overhangs) and every candidate is ranked by the trimmed RMSE of its height residuals.

The unit shapes are those of the compiler's constructions (:mod:`arcpro_geo.dsl.roofgeom`,
docs/compiler.md), with edge ``k`` the contour edge from vertex k to k+1 and ``d_k(p)`` the
distance of ``p`` from that edge's line (positive inside a counter-clockwise contour):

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
import shapely

from arcpro_geo.dsl import Layer, Program, Roof
from arcpro_geo.dsl.rings import next_rows
from arcpro_geo.dsl.roofcheck import is_convex
from arcpro_geo.dsl.roofgeom import (centroid_distances, edge_distances, edge_frames, inradius, roof_run,
                                     shape_from_distances)

#: Trimming: rounds of refitting, each on the points whose residual is within this quantile.
TRIM_ROUNDS = 3
TRIM_KEEP = 0.9
#: A fitted rise below this (m) is no roof pitch: the candidate is dropped in favour of flat.
MIN_RISE_M = 0.3
MIN_EAVE_M = 1.0
#: A fitted roof steeper than this (degrees; a mansard's lower slope) is no roof: a shed rising at 80 degrees from a wall
#: is the wall's own points (a tilted scan lights facades), not a roof.
MAX_PITCH_DEG = 70.0
#: Edges within this angle (degrees) of an axis of the outline's minimum rectangle orient roofs.
AXIS_TOL_DEG = 12.0


@dataclass(frozen=True)
class RoofFit:
    program: Program
    rmse_m: float  # trimmed RMSE of the height residuals
    kind: str  # "flat", "shed@3", "gable@0", ...
    shape: np.ndarray | None = None  # its unit shape at the fitted points (N,), when kept


def orienting_edges(contour) -> list[int]:
    """Edge indices that orient roofs: the longest edge along each direction of the outline's
    two main axes (the minimum-area rectangle's), and the longest antiparallel one (for sheds)."""
    c = np.asarray(contour, dtype=np.float64)
    rect = shapely.get_coordinates(shapely.oriented_envelope(shapely.polygons(c)))  # minimum_rotated_rectangle
    ax = rect[1] - rect[0]
    base = math.atan2(ax[1], ax[0])
    d = next_rows(c) - c  # the next vertex minus this one
    length = np.linalg.norm(d, axis=1)
    ang = np.arctan2(d[:, 1], d[:, 0])
    # the four directions base + k * 90 degrees, each target as the scalar loop computed it
    target = np.array([base + k * math.pi / 2 for k in range(4)])
    diff = np.abs((ang[None, :] - target[:, None] + math.pi) % (2 * math.pi) - math.pi)
    near = diff <= math.radians(AXIS_TOL_DEG)
    # per direction the longest edge near it (the first of equal lengths, as argmax takes it)
    best = np.argmax(np.where(near, length[None, :], -np.inf), axis=1)
    return sorted({int(b) for b, ok in zip(best, near.any(axis=1)) if ok})


def _trimmed_lsq(z: np.ndarray, F: np.ndarray, pitched: np.ndarray):
    """Per column k of ``F`` (N, K): (eave, rise, trimmed rmse) of ``z ~ eave + rise * F[:, k]``
    (rise fixed at 0 where ``pitched[k]`` is False), refitted on the best ``TRIM_KEEP`` residuals,
    all columns at once (closed-form 2x2 normal equations with 0/1 weights; rows of the (K, N)
    transposes, so the sums are contiguous and the partition runs along rows)."""
    n_pts, n_cols = F.shape
    Ft = np.ascontiguousarray(F.T)
    n_keep = max(int(math.ceil(TRIM_KEEP * n_pts)), 1)
    # the first round weighs every point: w * F is F itself and the count is the number of points
    # (the same values as the weighted expressions below, without computing them)
    w = np.ones((n_cols, n_pts))
    n, wF = np.full(n_cols, float(n_pts)), Ft
    for rnd in range(TRIM_ROUNDS + 1):
        if rnd:
            n = np.count_nonzero(keep, axis=1).astype(np.float64)  # w.sum(1): a count of ones is exact
            w = keep.astype(np.float64)
            wF = w * Ft
        sf, sz = wF.sum(1), w @ z
        sff, sfz = np.einsum("kn,kn->k", wF, Ft), wF @ z
        det = n * sff - sf * sf
        ok = pitched & (np.abs(det) > 1e-12 * np.maximum(n * sff, 1e-300))
        r = np.where(ok, (n * sfz - sf * sz) / np.where(ok, det, 1.0), 0.0)
        n1 = np.maximum(n, 1)
        e = np.where(ok, (sz - r * sf) / n1, sz / n1)
        res = np.abs(z[None, :] - (e[:, None] + r[:, None] * Ft))
        thr = np.partition(res, n_keep - 1, axis=1)[:, n_keep - 1]
        keep = res <= thr[:, None]
    w = keep.astype(np.float64)
    rmse = np.sqrt(np.einsum("kn,kn->k", w, res * res) / np.maximum(np.count_nonzero(keep, axis=1).astype(np.float64), 1))
    return e, r, rmse


def _shape_columns(c: np.ndarray, kinds, xy: np.ndarray, DV: np.ndarray | None = None,
                   inr: float | None = None, dc: np.ndarray | None = None) -> np.ndarray:
    """(N, K) unit shapes of every kind, sharing the point-to-edge distances (the values of
    :func:`arcpro_geo.dsl.roofgeom.unit_shape`, the same arithmetic for all sheds and all gables
    at once); ``DV``, ``inr`` and ``dc`` as :func:`arcpro_geo.dsl.roofgeom.shape_from_distances`
    takes them, computed here when None."""
    a, nrm = edge_frames(c)
    D = xy @ nrm.T - np.einsum("ek,ek->e", a, nrm)  # edge_distances as one product: (N, E)
    DV = edge_distances(c, c) if DV is None else DV
    F = np.zeros((len(xy), len(kinds)))
    for roof_type in ("shed", "gable"):
        cols = np.array([j for j, (t, _) in enumerate(kinds) if t == roof_type], dtype=np.int64)
        if not len(cols):
            continue
        edges = np.array([kinds[j][1] for j in cols], dtype=np.int64)
        lo, hi = DV[:, edges].min(axis=0), DV[:, edges].max(axis=0)
        ok = hi - lo > 0  # a degenerate range is no roof: its column stays 0
        cols, edges, lo, hi = cols[ok], edges[ok], lo[ok], hi[ok]
        if roof_type == "shed":
            F[:, cols] = (D[:, edges] - lo) / (hi - lo)
        else:
            m = 0.5 * (lo + hi)
            F[:, cols] = 1.0 - np.abs(D[:, edges] - m) / (m - lo)
    for j, (t, k) in enumerate(kinds):
        if t in ("hip", "pyramid"):
            F[:, j] = shape_from_distances(c, t, k, D, DV, inr, dc)
        elif t not in ("flat", "shed", "gable"):
            raise ValueError(f"unknown roof type {t!r}")
    return np.clip(F, 0.0, 1.0, out=F)


def _candidates(outline, pts_local: np.ndarray):
    """The columns every roof fit shares: (contour as a tuple of (x, y) floats, kinds, unit shapes
    (N, K), eave, rise, trimmed rmse, usable (K,) bool), or None with fewer than 3 points or vertices. A column is usable where
    its eave is at least ``MIN_EAVE_M`` and a pitched roof rises at least ``MIN_RISE_M`` and no
    steeper than ``MAX_PITCH_DEG``. The outline's geometry (edge distances of its vertices, a hip's
    inradius, a pyramid's apex distances) is computed once for all kinds."""
    c = np.asarray(outline, dtype=np.float64)
    pts = np.asarray(pts_local, dtype=np.float64)
    if len(pts) < 3 or len(c) < 3:
        return None
    xy, z = pts[:, :2], pts[:, 2]
    kinds: list[tuple[str, int]] = [("flat", 0)]
    edges = orienting_edges(c)
    kinds += [("shed", k) for k in edges] + [("gable", k) for k in edges]
    inr = dc = None
    if is_convex(c):
        kinds += [("hip", 0), ("pyramid", 0)]
        inr, dc = inradius(c), centroid_distances(c)
    DV = edge_distances(c, c)
    F = _shape_columns(c, kinds, xy, DV, inr, dc)
    pitched = np.array([t != "flat" for t, _ in kinds])
    eave, rise, rmse = _trimmed_lsq(z, F, pitched)
    max_slope = math.tan(math.radians(MAX_PITCH_DEG))
    usable = np.zeros(len(kinds), dtype=bool)
    for col, ((roof_type, k), e, r, err) in enumerate(zip(kinds, eave, rise, rmse)):
        if e < MIN_EAVE_M or not np.isfinite(err):
            continue
        if roof_type != "flat" and (r < MIN_RISE_M or r > max_slope * roof_run(c, roof_type, k, DV, inr, dc)):
            continue
        usable[col] = True
    return tuple((float(x), float(y)) for x, y in c), kinds, F, eave, rise, rmse, usable


def _roof_fit(contour: tuple, kinds, F, eave, rise, rmse, col: int, name: str, keep_shape: bool) -> RoofFit:
    roof_type, k = kinds[col]
    r = rise[col]
    roof = None if roof_type == "flat" else Roof(roof_type, float(r), k if roof_type in ("shed", "gable") else 0)
    layer = Layer(name, None, float(eave[col]), contour, roof)
    label = roof_type if roof_type in ("flat", "hip", "pyramid") else f"{roof_type}@{k}"
    shape = F[:, col] if keep_shape and roof_type != "flat" else None
    return RoofFit(Program(0.0, (layer,)), float(rmse[col]), label, shape)


def fit_roofs(outline, pts_local: np.ndarray, name: str = "L1", keep_shape: bool = False) -> list[RoofFit]:
    """Every usable single-layer roof candidate on ``outline``, best (lowest trimmed RMSE) first;
    ``keep_shape`` keeps each candidate's unit shape at the points (``RoofFit.shape``)."""
    found = _candidates(outline, pts_local)
    if found is None:
        return []
    contour, kinds, F, eave, rise, rmse, usable = found
    out = [_roof_fit(contour, kinds, F, eave, rise, rmse, col, name, keep_shape) for col in np.nonzero(usable)[0]]
    return sorted(out, key=lambda f: f.rmse_m)


def best_roof_fit(outline, pts_local: np.ndarray, name: str = "L1", keep_shape: bool = False) -> RoofFit | None:
    """``fit_roofs(...)[0]`` (None where it is empty) without building the other candidates: the
    first usable kind with the lowest trimmed RMSE, as the stable sort puts it first."""
    found = _candidates(outline, pts_local)
    if found is None:
        return None
    contour, kinds, F, eave, rise, rmse, usable = found
    cols = np.nonzero(usable)[0]
    if not len(cols):
        return None
    col = min(cols.tolist(), key=lambda j: float(rmse[j]))
    return _roof_fit(contour, kinds, F, eave, rise, rmse, col, name, keep_shape)
