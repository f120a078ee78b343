"""Several roofed parts on one outline: split the footprint where the roof changes, fit each part.

Real buildings under one registered footprint are often several houses (terraces split by party
walls), a main house with an annex, or one roof with a change of eave height. One primitive on
the whole outline cannot follow that. :func:`fit_parts` searches, greedily, for straight cuts
across the outline (perpendicular to either axis of its minimum rectangle, at a few positions and
where the heights step) and for corner boxes (a rectangle cut out of one corner: a lower wing, a
taller corner house) that split it into parts whose own best primitive
(:func:`arcpro_geo.refine.roof_fit.fit_roofs`) explains the points' heights much better, and
returns the program of touching roots with one roof each. A cut is kept only if it lowers the robust cost ``sum(min(r_i^2, tau^2))`` of the
height residuals by at least ``min_gain`` and every part keeps enough points and area, so a
building that one roof explains stays one part.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import shapely
from shapely.geometry import Polygon

from arcpro_geo.dsl import Layer, Program
from arcpro_geo.compiler.surfacecheck import clearance
from arcpro_geo.dsl.roofgeom import unit_shape

from .outline import simplify_outline
from .roof_fit import best_roof_fit

#: Residuals beyond ``tau`` (m) count as outliers (chimneys, trees, neighbours' overhangs). Where a
#: building's parts differ by storeys a residual of a metre is structure, not clutter: with 0.6 m
#: every residual of one roof over a stepped building saturated and no cut paid. With the facade
#: points out of the fit, 1.0 m beat 0.6 m on Delft at every density and on synthetic scans;
#: 1.5 m was a little better still on Delft's dense cloud but let a sparse roof's chimney points
#: (a few of 40) pay for cuts of their own (benchmarks/roof_fit_ablation.py, tests).
TAU_M = 1.0
CUTS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)  # positions along each axis, as shares of its span
#: Cuts are also tried where the heights step: along each axis the points are binned in strips
#: STEP_BIN_M wide, and between neighbouring strips (empty ones skipped) whose upper heights (the
#: STEP_QUANTILE of their points' heights: the roof, not the facade points below it) differ by more
#: than STEP_JUMP_M a cut is tried at their border, the STEP_CUTS largest steps per axis. A party
#: wall between two eave heights rarely lies on one of the fixed shares above; without a cut on it
#: the fit imitates the step with a steep shed or a sliver part.
#: Strips are wider where the points are sparse, so that a strip holds about STEP_POINTS of them
#: (the upper height of one or two points is noise, and every spurious step is one more cut that
#: may fit noise); strips with fewer than 2 points are skipped.
STEP_BIN_M = 1.0
STEP_POINTS = 5
STEP_QUANTILE = 0.8
STEP_JUMP_M = 1.0
STEP_CUTS = 3
#: A step this close (m) to a corner of the outline is cut through the corner: party walls stand at
#: the outline's jogs, and a cut a few centimetres beside a corner would leave a sliver edge.
STEP_SNAP_M = 0.5
#: Corner boxes: a rectangle cut out of one corner of a part (a lower wing, a taller corner house,
#: a terrace), i.e. two cuts neither of which pays alone. They are ranked without fitting them, on
#: the part's own fit: its points' height residuals (clipped to +-BOX_CLIP_M) are summed, with
#: their moments, in cells of the part's minimum rectangle (BOX_CELL_M, or wider so that a cell holds
#: about BOX_CELL_POINTS points), and for every corner and box size 2D prefix sums give how much
#: a plane inside the box and one outside explain of the residuals beyond one plane on all of them.
#: The best box of each corner is a candidate and the BOX_CANDIDATES best candidates are fitted as
#: parts like any cut (0: no corner boxes; with 2, the default, they win on every set of
#: benchmarks/roof_fit_ablation.py). A box must hold BOX_MIN_POINTS points and lower the
#: cost by BOX_MIN_GAIN outliers' worth (tau^2 each) besides the cut rules below: with few points,
#: a box can always be drawn round a chimney's point or two and its roof bent to them.
#: Measured one setting against the other (docs/run.md, "What each rule of the roof fit buys"):
#: planes beat one height offset per side on synthetic scans and matched it on Delft; placing the
#: box edges by the points instead of the cells lost on Delft, whose wings end at the outline's
#: corners (where the edges are snapped, STEP_SNAP_M); 1 and 3 candidates instead of 2 differed by
#: noise.
BOX_CANDIDATES = 2
BOX_CLIP_M = 3.0
BOX_CELL_M = 0.25
BOX_CELL_POINTS = 0.25
BOX_MIN_POINTS = 10
BOX_MIN_GAIN = 2.0
#: Straight cuts can be ranked the same way before any is fitted (:func:`cut_gains`: a plane on
#: either side of the cut): with CUT_CANDIDATES > 0 only that many of them are fitted. 0 fits every
#: straight cut (the default).
CUT_CANDIDATES = 0
MIN_GAIN = 0.08  # a cut must lower the robust cost by this share
#: ... and by at least this squared height (m) per point of the part: once one roof explains the
#: points to within their noise, lowering the cost further is fitting the noise (with few points, a
#: cut can always lower it by a share).
NOISE_FLOOR_M = 0.1
#: The fewest points a part may keep. Few points still fix an eave and a rise (the cut must pass the
#: two gains above): on Delft thinned to 0.3 points/m2, 3 instead of 25 took the candidate's median
#: RMSE against the dense points from 0.641 to 0.443 m, on 0.3 points/m2 synthetic scans from 0.81
#: to 0.52 m, and no single-roof synthetic building was split (docs/model_gis.md).
MIN_PART_POINTS = 3
#: The smallest part (m2): a dormer, a porch roof, a bay. On Delft 4 instead of 12 took the fitted
#: candidate's median RMSE against the dense points from 0.299 to 0.246 m (8.3 points/m2) and from
#: 0.318 to 0.265 m (1 point/m2). 2 m2, with the share of the gain above at 8 % instead of 15 %,
#: took the fit alone from 0.205 / 0.225 to 0.190 / 0.205 m median / mean dense, lowered the means
#: at 1 and 0.3 points/m2 (0.249 -> 0.239, 0.376 -> 0.371 m) and left their medians level
#: (docs/bench/parts_fit_sweep.json; the whole run: docs/bench/delft_gis.json), for more parts
#: (60 triangles instead of 52 dense) and about 1.3x the fit time. A
#: noise floor of 0.05 m instead of 0.1 fitted the dense points closer still (median 0.188 against
#: 0.190 m), but cut a flat house's lit facade off as a part of its own (the points' noise is about
#: 0.05 m).
MIN_PART_AREA_M2 = 2.0
#: ... and no narrower than this (m) across the cut: a facade's points (the scan's tilt lights walls)
#: must not become a low roof strip of their own along the wall. 0.5 m fitted dense Delft's points
#: closer still (median 0.180 against 0.190 m, docs/bench/parts_fit_sweep.json), but by strips such
#: as a 0.55 m wide gable rising 7 m against the wall of the taller part beside it (a
#: self-intersecting shell on a demo building, val3dity 306).
MIN_PART_WIDTH_M = 1.0
#: Cuts are ranked on at most this many of a part's points (evenly strided); the chosen parts are
#: then fitted on all of them. A dense roof's two fitted parameters need far fewer points than
#: AHN3's 5,000 per house, and the search is ~28 fits per part (docs/performance.md measures it).
SEARCH_POINTS = 1500


@dataclass(frozen=True)
class PartsFit:
    program: Program
    cost: float  # robust cost of the height residuals over all points
    parts: int
    kinds: tuple[str, ...]
    #: the programs of the greedy search's earlier steps, the one before the last split first (down
    #: to the single part): a caller whose compiler refuses ``program`` can fall back on them
    earlier: tuple[Program, ...] = ()

    def first(self, attempt):
        """The first result of ``attempt(program)`` that is not None, over ``program`` and then the
        ``earlier`` steps (one split fewer each), or None: where a compiler refuses the parts (a
        sliver between two of them), the search's step before is taken, and so on. Both users of
        the parts fit (``arcpro run``'s fitted candidate, ``arcpro predict``'s roof fit) fall back
        this way."""
        for program in (self.program, *self.earlier):
            found = attempt(program)
            if found is not None:
                return found
        return None


_UNSEARCHED = object()


@dataclass
class _Part:
    ring: tuple
    mask: np.ndarray  # which of the building's points lie in it
    layer: Layer
    kind: str
    cost: float
    split: object = None  # its best split once searched (_UNSEARCHED before)

    def __post_init__(self):
        self.split = _UNSEARCHED


def _required(cost: float, n: int) -> float:
    """The cost a split of a part with cost ``cost`` over ``n`` points must get below."""
    return min(cost * (1.0 - MIN_GAIN), cost - n * NOISE_FLOOR_M ** 2)


def _robust_cost(residual: np.ndarray, tau: float) -> float:
    return float(np.minimum(residual ** 2, tau ** 2).sum())


def _fit_part(ring, pts: np.ndarray, mask: np.ndarray, tau: float) -> _Part | None:
    if mask.sum() < 3:
        return None
    own = pts[mask]
    fit = best_roof_fit(ring, own, keep_shape=True)
    if fit is None:
        return None
    layer = fit.program.layers[0]
    z = own[:, 2]
    model = layer.h if layer.roof is None else layer.h + layer.roof.rise * fit.shape
    return _Part(ring, mask, layer, fit.kind, _robust_cost(z - model, tau))


def _fit_pair(side1, side2, m1: np.ndarray, m2: np.ndarray, pts: np.ndarray, tau: float,
              limit: float) -> tuple[_Part, _Part] | None:
    """The two sides of a cut fitted, or None where either has no usable ring or cannot be
    fitted, or their costs do not sum to below ``limit``; ``side1`` and ``side2`` are rings, or
    callables that make them (None where the side is no usable part). The side with more points
    is made and fitted first, and where its cost alone reaches ``limit`` the other is neither made
    nor fitted: costs are never negative, so the sum could not get below it either (the same
    answer as fitting both, for about three quarters of the fits)."""
    sides = [(side1, m1), (side2, m2)]
    first = 0 if m1.sum() >= m2.sum() else 1
    out = [None, None]
    for k in (first, 1 - first):
        make, mask = sides[k]
        ring = make() if callable(make) else make
        if ring is None:
            return None
        out[k] = _fit_part(ring, pts, mask, tau)
        if out[k] is None or out[k].cost >= limit:
            return None
    p1, p2 = out
    return (p1, p2) if p1.cost + p2.cost < limit else None


def _half(poly: Polygon, origin: np.ndarray, axis: np.ndarray, at: float, side: int):
    """Side 0 (before) or 1 (after) of the line through ``origin + at * axis`` perpendicular to
    ``axis``."""
    normal = np.array([-axis[1], axis[0]])
    big = 1e4
    c = origin + at * axis
    lo, hi = (c - big * axis, c) if side == 0 else (c, c + big * axis)
    return poly.intersection(Polygon([tuple(lo + big * normal), tuple(hi + big * normal), tuple(hi - big * normal),
                                      tuple(lo - big * normal)]))


def _halves(poly: Polygon, origin: np.ndarray, axis: np.ndarray, at: float):
    """Both sides of the line through ``origin + at * axis`` perpendicular to ``axis``."""
    return _half(poly, origin, axis, at, 0), _half(poly, origin, axis, at, 1)


#: Vertices of a part closer than this (m) are one.
REPEATED_M = 1e-3
#: A split part whose outline comes closer to itself than this (m), a vertex to an edge that is not
#: its own, is pinched: two pieces joined at a point, or by a neck no wall can stand in. Such a
#: split is not taken (a corner box whose corner lands a fraction of a millimetre from a corner of
#: a slightly skewed outline leaves one; val3dity snaps the two and finds the ring
#: self-intersecting). Only necks the split makes count: a part of an outline that already comes
#: that close to itself (cadastral outlines often do, to a fraction of a millimetre) may be split
#: as long as neither side comes closer to itself than the outline did.
NECK_M = 0.01


def _as_ring(geom, neck_m: float = NECK_M):
    """The simplified outline of one side of a split, or None where the split leaves no usable
    part: too small, in pieces, or closer to itself than ``neck_m``."""
    if geom.is_empty or geom.area < MIN_PART_AREA_M2:
        return None
    if geom.geom_type != "Polygon":
        parts = [g for g in getattr(geom, "geoms", []) if g.geom_type == "Polygon"]
        if len(parts) != 1:
            return None  # a cut that leaves a part in pieces is not a party wall
        geom = parts[0]
    # a cut through a corner of the outline leaves that corner twice (to rounding): one vertex
    ring = simplify_outline(shapely.remove_repeated_points(geom, tolerance=REPEATED_M))
    return None if ring is None or clearance(ring) < neck_m else ring


def split_neck(ring) -> float:
    """The least clearance a side of a split of the part ``ring`` must keep: ``NECK_M``, or the
    part's own clearance where its outline already comes closer to itself (less a micrometre, for
    the clipping's rounding)."""
    return min(NECK_M, clearance(ring) - 1e-6)


def _search_subset(mask: np.ndarray, search_points: int | None) -> np.ndarray | None:
    """A mask of at most ``search_points`` of ``mask``'s points, evenly strided through their
    order (scan order, so spread over the roof), or None when all of them are few enough."""
    sel = np.nonzero(mask)[0]
    if search_points is None or len(sel) <= search_points:
        return None
    sub = np.zeros(len(mask), dtype=bool)
    sub[sel[np.unique(np.linspace(0, len(sel) - 1, search_points).round().astype(np.int64))]] = True
    return sub


def _best_split(part: _Part, pts: np.ndarray, tau: float,
                search_points: int | None = None) -> tuple[_Part, _Part] | None:
    """The cut whose two parts lower ``part``'s robust cost most (by at least ``MIN_GAIN``), or
    None. With more than ``search_points`` points, the cuts are ranked on an even subset of them
    (the part's own cost measured on the same subset) and only the winner is refitted on every
    point, where its gain is checked again."""
    sub = _search_subset(part.mask, search_points)
    if sub is not None:
        ref = _fit_part(part.ring, pts, sub, tau)
        if ref is None:
            return None
        found = _rank_cuts(part, pts, tau, sub, ref.cost)
        if found is None:
            return None
        (r1, m1), (r2, m2), _ = found
        return _fit_pair(r1, r2, m1, m2, pts, tau, _required(part.cost, int(part.mask.sum())))
    found = _rank_cuts(part, pts, tau, None, part.cost)
    return None if found is None else found[2]


def step_positions(proj: np.ndarray, z: np.ndarray, lo: float, span: float) -> list[float]:
    """Shares of ``span`` (from ``lo``) where the points' upper heights step between neighbouring
    strips (see ``STEP_JUMP_M``), the largest steps first, at most ``STEP_CUTS``. Each position is
    placed by the points of the two strips: where it best separates those above the middle of the
    two heights from those below it (a party wall inside a strip is found to within the points'
    spacing, not the strip's width)."""
    if len(z) < 2 or not math.isfinite(STEP_JUMP_M):
        return []
    nb = int(span // max(STEP_BIN_M, STEP_POINTS * span / len(z)))
    if nb < 2:
        return []
    width = span / nb
    b = np.clip(((proj - lo) / width).astype(np.int64), 0, nb - 1)
    order = np.lexsort((z, b))
    counts = np.bincount(b, minlength=nb)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    full = np.nonzero(counts >= 2)[0]
    upper = z[order][starts[full] + np.floor(STEP_QUANTILE * (counts[full] - 1)).astype(np.int64)]
    jump = np.abs(np.diff(upper))
    steps = np.nonzero(jump > STEP_JUMP_M)[0]
    out = []
    for k in steps[np.argsort(-jump[steps], kind="stable")][:STEP_CUTS]:
        i, j = full[k], full[k + 1]
        inside = (b >= i) & (b <= j)
        order_w = np.argsort(proj[inside], kind="stable")
        pw = proj[inside][order_w]
        high = z[inside][order_w] > (upper[k] + upper[k + 1]) / 2
        wrong = high if upper[k] < upper[k + 1] else ~high  # on the left: the points of the other side
        err = np.concatenate([[0], np.cumsum(wrong)]) + (np.count_nonzero(~wrong) - np.concatenate([[0], np.cumsum(~wrong)]))
        cut = int(np.argmin(err))
        at = (pw[cut - 1] + pw[cut]) / 2 if 0 < cut < len(pw) else lo + (i + 1 + j) / 2 * width
        out.append(float((at - lo) / span))
    return out


def _snap_to_corner(at: float, corners: np.ndarray) -> float:
    """``at`` moved onto the nearest of ``corners`` (positions along an axis) within STEP_SNAP_M."""
    near = corners[np.argmin(np.abs(corners - at))]
    return float(near) if abs(near - at) <= STEP_SNAP_M else at


def box_candidates(part: _Part, pts: np.ndarray, rect: np.ndarray, sel: np.ndarray, k: int | None = None):
    """Up to ``k`` corner boxes of ``part`` worth fitting, best first: each a (4, 2) rectangle in
    the frame of ``pts`` (see ``BOX_CANDIDATES``). ``sel`` indexes the part's points the ranking may
    read; ``rect`` is the part's minimum rectangle; ``k`` None is ``BOX_CANDIDATES`` as the module
    has it at the call."""
    k = BOX_CANDIDATES if k is None else k
    if k <= 0 or len(sel) < 2 * MIN_PART_POINTS:
        return []
    e1, e2 = rect[1] - rect[0], rect[3] - rect[0]
    span1, span2 = float(np.hypot(*e1)), float(np.hypot(*e2))
    if min(span1, span2) < 2 * MIN_PART_WIDTH_M:
        return []
    a1, a2 = e1 / span1, e2 / span2
    xy = pts[sel, :2] - rect[0]
    s, t = xy @ a1, xy @ a2
    res = _clipped_residuals(part, pts, sel)
    cell = max(BOX_CELL_M, math.sqrt(span1 * span2 * BOX_CELL_POINTS / len(sel)))
    n1, n2 = int(span1 // cell), int(span2 // cell)
    if n1 < 2 or n2 < 2:
        return []
    c1, c2 = span1 / n1, span2 / n2
    i = np.clip((s / c1).astype(np.int64), 0, n1 - 1)
    j = np.clip((t / c2).astype(np.int64), 0, n2 - 1)
    uv = xy - xy.mean(axis=0)
    mom = np.stack([np.bincount(i * n2 + j, weights=w, minlength=n1 * n2)
                    for w in _moments(uv[:, 0], uv[:, 1], res).T]).reshape(10, n1, n2)
    # prefix[:, a, b]: the cells below a along the first axis and below b along the second
    prefix = np.zeros((10, n1 + 1, n2 + 1))
    prefix[:, 1:, 1:] = mom.cumsum(1).cumsum(2)
    m_all = prefix[:, -1, -1]
    n_all, sse_all = m_all[0], float(_plane_sse(m_all))
    k1, k2 = np.arange(1, n1 + 1), np.arange(1, n2 + 1)  # a box's size in cells
    w1, w2 = np.meshgrid(k1 * c1, k2 * c2, indexing="ij")
    fits = ((w1 >= MIN_PART_WIDTH_M) & (w2 >= MIN_PART_WIDTH_M) & (span1 - w1 >= MIN_PART_WIDTH_M)
            & (span2 - w2 >= MIN_PART_WIDTH_M) & (w1 * w2 >= MIN_PART_AREA_M2))
    ring = np.asarray(part.ring) - rect[0]
    corners1, corners2 = ring @ a1, ring @ a2
    found = []
    for flip1 in (False, True):
        for flip2 in (False, True):
            # the moments of the box of (p+1) x (q+1) cells from this corner, from the one prefix table
            rows = (prefix[:, -1:, :] - prefix[:, n1 - k1, :]) if flip1 else prefix[:, k1, :]
            m_in = (rows[:, :, -1:] - rows[:, :, n2 - k2]) if flip2 else rows[:, :, k2]
            n_in = m_in[0]
            n_out = n_all - n_in
            gain = sse_all - _plane_sse(m_in) - _plane_sse(m_all[:, None, None] - m_in)
            ok = fits & (n_in >= max(MIN_PART_POINTS, BOX_MIN_POINTS)) & (n_out >= MIN_PART_POINTS)
            gain = np.where(ok, gain, -np.inf)
            best = int(np.argmax(gain))
            g = float(gain.flat[best])
            if not math.isfinite(g) or g <= 0:
                continue
            p, q = np.unravel_index(best, gain.shape)
            if m_in[3, p, q] / n_in[p, q] < (m_all[3] - m_in[3, p, q]) / n_out[p, q]:
                # a lower box: the boxes that hold the same points as the best (they end in cells
                # without points, where the facade rule took a lower roof's points along the taller
                # wall) reach to that wall; the largest of them does
                tied = np.argwhere(gain >= g - 1e-9 * max(abs(g), 1.0))
                p = int(tied[:, 0].max())
                q = int(tied[tied[:, 0] == p, 1].max())
            w1, w2 = float((p + 1) * c1), float((q + 1) * c2)
            lo1, hi1 = (span1 - w1, span1) if flip1 else (0.0, w1)
            lo2, hi2 = (span2 - w2, span2) if flip2 else (0.0, w2)
            # the inner edges through an outline corner close by (a jog where the wing starts)
            if flip1:
                lo1 = _snap_to_corner(lo1, corners1)
            else:
                hi1 = _snap_to_corner(hi1, corners1)
            if flip2:
                lo2 = _snap_to_corner(lo2, corners2)
            else:
                hi2 = _snap_to_corner(hi2, corners2)
            box = np.array([rect[0] + lo1 * a1 + lo2 * a2, rect[0] + hi1 * a1 + lo2 * a2,
                            rect[0] + hi1 * a1 + hi2 * a2, rect[0] + lo1 * a1 + hi2 * a2])
            found.append((g, box))
    found.sort(key=lambda f: -f[0])
    return [box for _, box in found[:k]]


def _clipped_residuals(part: _Part, pts: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The heights of ``pts[idx]`` above ``part``'s own roof, clipped to +-``BOX_CLIP_M`` (a chimney
    or a tree weighs no more than a storey): what the box and cut rankings explain with planes."""
    return np.clip(pts[idx, 2] - _surface(part.layer, pts[idx]), -BOX_CLIP_M, BOX_CLIP_M)


def _moments(u: np.ndarray, v: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(N, 10) per-point moments [1, u, v, r, uu, uv, vv, ur, vr, rr] (see :func:`_plane_sse`)."""
    return np.column_stack([np.ones_like(r), u, v, r, u * u, u * v, v * v, u * r, v * r, r * r])


def _plane_sse(m: np.ndarray) -> np.ndarray:
    """(10, ...) moments [n, u, v, r, uu, uv, vv, ur, vr, rr] -> the squared residual of the best
    plane r = a + b u + c v through them (0 where fewer than 3 points): ``rr - b' A^-1 b`` with
    A's inverse by its adjugate (elementwise, for every box or cut at once)."""
    n, su, sv, sr, suu, suv, svv, sur, svr, srr = m
    eps = 1e-9 * (n + suu + svv + 1.0)  # a ridge: collinear points give the best line's residual
    a00, a11, a22 = n + eps, suu + eps, svv + eps
    c00 = a11 * a22 - suv * suv
    c01 = sv * suv - su * a22
    c02 = su * suv - sv * a11
    c11 = a00 * a22 - sv * sv
    c12 = su * sv - a00 * suv
    c22 = a00 * a11 - su * su
    det = a00 * c00 + su * c01 + sv * c02
    with np.errstate(divide="ignore", invalid="ignore"):
        fit = (sr * (c00 * sr + c01 * sur + c02 * svr) + sur * (c01 * sr + c11 * sur + c12 * svr)
               + svr * (c02 * sr + c12 * sur + c22 * svr)) / det
    return np.where(n >= 3, np.maximum(srr - np.nan_to_num(fit), 0.0), 0.0)


def cut_gains(part: _Part, pts: np.ndarray, ranked: np.ndarray, origin: np.ndarray, cuts) -> np.ndarray:
    """For each straight cut ``(axis, position)`` (positions along ``axis`` from ``origin``), how
    much a plane on either side explains of the part's height residuals (clipped to
    +-``BOX_CLIP_M``) beyond one plane on all of them: a ranking of cuts from prefix sums of the
    residuals' moments, no fit per cut (see ``CUT_CANDIDATES``)."""
    xy = pts[ranked, :2] - pts[ranked, :2].mean(axis=0)
    r = _clipped_residuals(part, pts, ranked)
    out = np.zeros(len(cuts))
    by_axis: dict[tuple, list[int]] = {}
    for k, (axis, _) in enumerate(cuts):
        by_axis.setdefault(tuple(np.round(axis, 12)), []).append(k)
    for key, ks in by_axis.items():
        axis = np.asarray(key)
        u, v = xy @ axis, xy @ np.array([-axis[1], axis[0]])
        proj = (pts[ranked, :2] - origin) @ axis
        order = np.argsort(proj, kind="stable")
        f = _moments(u, v, r)[order]
        cum = np.vstack([np.zeros(10), np.cumsum(f, axis=0)])
        total = cum[-1]
        idx = np.searchsorted(proj[order], [cuts[k][1] for k in ks], side="left")
        left = cum[idx]
        gain = _plane_sse(total) - _plane_sse(left.T) - _plane_sse((total - left).T)
        out[ks] = gain
    return out


def _rank_cuts(part: _Part, pts: np.ndarray, tau: float, sub: np.ndarray | None, ref_cost: float):
    """((ring, full mask) of each side, (part, part) fitted on ``sub`` or all points) of the best
    cut (straight, or a corner box) whose cost gets below ``_required(ref_cost, points ranked)``, or
    None."""
    sel = np.nonzero(part.mask)[0]
    best, best_cost = None, _required(ref_cost, len(sel) if sub is None else int((part.mask & sub).sum()))
    if best_cost <= 0:
        # one roof already explains the points to within their noise (NOISE_FLOOR_M): a split would
        # have to cost less than nothing, and costs are sums of squares, so no cut is tried
        return None
    poly = Polygon(part.ring)
    rect = np.asarray(poly.minimum_rotated_rectangle.exterior.coords)[:4]
    neck = split_neck(part.ring)

    def consider(side1, side2, m1, below=math.inf):
        """``side1`` and ``side2`` make a side's ring (or None) when called: a side whose partner
        already costs too much is never built (every way out below leaves ``best`` as it is, so
        the order of the checks does not change the answer)."""
        nonlocal best, best_cost
        m2 = part.mask & ~m1
        if m1.sum() < MIN_PART_POINTS or m2.sum() < MIN_PART_POINTS:
            return
        found = _fit_pair(side1, side2, m1 if sub is None else m1 & sub, m2 if sub is None else m2 & sub, pts, tau,
                          min(best_cost, below))
        if found is not None:
            best, best_cost = ((found[0].ring, m1), (found[1].ring, m2), found), found[0].cost + found[1].cost

    straight = []  # (axis, the part's points along it, position of the cut)
    for e in (rect[1] - rect[0], rect[2] - rect[1]):
        span = float(np.hypot(*e))
        if span < 2 * math.sqrt(MIN_PART_AREA_M2) / 2:
            continue
        axis = e / span
        proj = (pts[sel, :2] - rect[0]) @ axis
        lo = float(((rect - rect[0]) @ axis).min())
        shares = list(CUTS)
        corners = (np.asarray(part.ring) - rect[0]) @ axis
        for q in step_positions(proj, pts[sel, 2], lo, span):
            # a step at a jog of the outline is cut through its corner
            q = (_snap_to_corner(lo + q * span, corners) - lo) / span
            if all(abs(q - c) * span > STEP_BIN_M / 2 for c in shares):  # not where a cut is tried already
                shares.append(q)
        for q in shares:
            if min(q, 1.0 - q) * span >= MIN_PART_WIDTH_M:
                straight.append((axis, proj, lo + q * span))
    ranked = sel if sub is None else np.nonzero(part.mask & sub)[0]
    if 0 < CUT_CANDIDATES < len(straight):
        gains = cut_gains(part, pts, ranked, rect[0], [(axis, at) for axis, _, at in straight])
        keep = set(np.argsort(-gains, kind="stable")[:CUT_CANDIDATES].tolist())
        straight = [c for k, c in enumerate(straight) if k in keep]  # tried in their own order, as all would be
    for axis, proj, at in straight:
        m1 = np.zeros(len(pts), dtype=bool)
        m1[sel[proj < at]] = True
        consider(lambda: _as_ring(_half(poly, rect[0], axis, at, 0), neck),
                 lambda: _as_ring(_half(poly, rect[0], axis, at, 1), neck), m1)
    for box in box_candidates(part, pts, rect, ranked):
        inside = Polygon(box)
        xy = pts[sel, :2] - box[0]
        u, v = box[1] - box[0], box[3] - box[0]
        if min(u @ u, v @ v) < MIN_PART_WIDTH_M ** 2:  # a box narrower than a part may be (or of no size)
            continue
        su, sv = xy @ u / (u @ u), xy @ v / (v @ v)
        m1 = np.zeros(len(pts), dtype=bool)
        m1[sel[(su >= 0) & (su < 1) & (sv >= 0) & (sv < 1)]] = True
        consider(lambda: _as_ring(poly.intersection(inside), neck), lambda: _as_ring(poly.difference(inside), neck), m1,
                 below=ref_cost - BOX_MIN_GAIN * tau ** 2)
    return best


#: Facade points: a point with a point more than FACADE_DROP_M higher within about FACADE_CELL_M x 1.5
#: horizontally (its own and the 8 neighbouring cells of a FACADE_CELL_M grid) lies under something
#: seen from above: a wall lit by the scan's tilt, not a roof (a roof would be steeper than 55
#: degrees over that distance). The height fit leaves them out: as heights they look like a low roof
#: along the wall, and cuts would isolate them as one.
FACADE_CELL_M = 0.5
FACADE_DROP_M = 1.5


def facade_points(pts: np.ndarray) -> np.ndarray:
    """(N,) bool: the points that lie under a higher point close by (see ``FACADE_DROP_M``)."""
    n = len(pts)
    if n < 2:
        return np.zeros(n, dtype=bool)
    ij = np.floor((pts[:, :2] - pts[:, :2].min(axis=0)) / FACADE_CELL_M).astype(np.int64) + 1
    shape = ij.max(axis=0) + 2
    top = np.full(tuple(shape), -np.inf)
    np.maximum.at(top, (ij[:, 0], ij[:, 1]), pts[:, 2])
    around = top.copy()
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                around[1:-1, 1:-1] = np.maximum(around[1:-1, 1:-1], top[1 + di:shape[0] - 1 + di, 1 + dj:shape[1] - 1 + dj])
    return around[ij[:, 0], ij[:, 1]] > pts[:, 2] + FACADE_DROP_M


def fit_parts(outline, pts_local: np.ndarray, max_parts: int = 6, tau: float | None = None,
              search_points: int | None = SEARCH_POINTS) -> PartsFit | None:
    """The best program of up to ``max_parts`` touching roofed roots on ``outline`` (local frame),
    or None when not even one part can be fitted. Cuts are ranked on at most ``search_points``
    points of a part (None: on all of them; see :func:`_best_split`). ``tau`` None is ``TAU_M``
    as the module has it at the call (so a benchmark can set it)."""
    pts = np.asarray(pts_local, dtype=np.float64)
    wall = facade_points(pts)
    if (~wall).sum() >= 3:
        pts = pts[~wall]
    ring = tuple(map(tuple, np.asarray(outline, dtype=np.float64)))
    if tau is None:
        tau = TAU_M
    whole = _fit_part(ring, pts, np.ones(len(pts), dtype=bool), tau)
    if whole is None:
        return None
    parts = [whole]

    def split_of(p: _Part):  # searched once per part
        if p.split is _UNSEARCHED:
            p.split = _best_split(p, pts, tau, search_points) if p.mask.sum() >= 2 * MIN_PART_POINTS else None
        return p.split

    steps = []
    while len(parts) < max_parts:
        options = [(i, s) for i, p in enumerate(parts) if (s := split_of(p)) is not None]
        if not options:
            break
        i, (a, b) = min(options, key=lambda o: o[1][0].cost + o[1][1].cost - parts[o[0]].cost)
        steps.append(list(parts))
        parts[i:i + 1] = [a, b]
    layers = _layers(parts)
    cost = sum(p.cost if (layer.h, layer.roof) == (p.layer.h, p.layer.roof) else _robust_cost(pts[p.mask, 2] - _surface(layer, pts[p.mask]), tau)
               for p, layer in zip(parts, layers))
    earlier = tuple(Program(0.0, _layers(s)) for s in reversed(steps))
    return PartsFit(Program(0.0, layers), cost, len(parts), tuple(p.kind for p in parts), earlier)


def _layers(parts: list) -> tuple[Layer, ...]:
    """The layers of ``parts``, their heights levelled (:func:`level_layers`)."""
    return level_layers([Layer(f"L{k + 1}", None, p.layer.h, p.ring, p.layer.roof) for k, p in enumerate(parts)],
                        [int(p.mask.sum()) for p in parts])


def level_layers(layers, weights) -> tuple[Layer, ...]:
    """``layers`` with their wall heights levelled (:func:`level_heights`) and then every shed's
    high eave (``h + rise``) within ``LEVEL_TOL_M`` of another layer's wall height moved to it, and
    high eaves within it of each other (and of no wall height) to their ``weights``-weighted mean.
    Where a shed rises to a neighbour's eave or to another shed's high side, the wall between them
    was a strip a fraction of a millimetre high (val3dity 204 on a demo building once the city file
    had rounded it away)."""
    layers = list(layers)
    heights = level_heights([l.h for l in layers], weights)
    layers = [l if h == l.h else replace(l, h=h) for l, h in zip(layers, heights)]
    sheds = [k for k, l in enumerate(layers) if l.roof is not None and l.roof.type == "shed"]
    if not sheds:
        return tuple(layers)
    tops = level_heights([layers[k].h + layers[k].roof.rise for k in sheds], [weights[k] for k in sheds])
    for k, top in zip(sheds, tops):
        walls = np.array([l.h for j, l in enumerate(layers) if j != k])
        if len(walls):
            near = walls[np.argmin(np.abs(walls - top))]
            if abs(near - top) < LEVEL_TOL_M:
                top = float(near)
        rise = top - layers[k].h
        if rise > 0 and top != layers[k].h + layers[k].roof.rise:
            layers[k] = replace(layers[k], roof=replace(layers[k].roof, rise=rise))
    return tuple(layers)


#: Parts whose wall (or eave) heights differ by less than this (m) get one height, their
#: point-weighted mean: the difference is below the points' noise, and where such parts touch, a
#: sliver of wall a fraction of a millimetre high stood between them (rounded away in the city
#: files, it left a collapsed face: val3dity 104 on a six-part demo building).
LEVEL_TOL_M = 0.05


def level_heights(heights, weights) -> list[float]:
    """``heights`` with each run of them within ``LEVEL_TOL_M`` of the next in height order replaced
    by the run's ``weights``-weighted mean."""
    h = np.asarray(heights, dtype=np.float64)
    w = np.maximum(np.asarray(weights, dtype=np.float64), 1e-12)
    out = h.copy()
    if len(h) < 2:
        return [float(v) for v in out]
    order = np.argsort(h, kind="stable")
    group = [order[0]]
    for k in list(order[1:]) + [None]:
        if k is not None and h[k] - h[group[-1]] < LEVEL_TOL_M:
            group.append(k)
            continue
        if len(group) > 1:
            out[group] = float(np.average(h[group], weights=w[group]))
        group = [k]
    return [float(v) for v in out]


def _surface(layer: Layer, pts: np.ndarray) -> np.ndarray:
    if layer.roof is None:
        return np.full(len(pts), layer.h)
    return layer.h + layer.roof.rise * unit_shape(layer.contour, layer.roof.type, layer.roof.edge, pts[:, :2])
