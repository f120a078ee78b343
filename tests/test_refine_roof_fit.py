"""Learning-free roof candidates recover the primitive that made the points."""
import math

import numpy as np
import pytest

from arcpro_geo.dsl.roofcheck import is_convex
from arcpro_geo.dsl.roofgeom import inradius, unit_shape
from arcpro_geo.refine.roof_fit import fit_roofs, orienting_edges

RECT = [(0.0, 0.0), (12.0, 0.0), (12.0, 8.0), (0.0, 8.0)]
ELL = [(0.0, 0.0), (10.0, 0.0), (10.0, 4.0), (4.0, 4.0), (4.0, 9.0), (0.0, 9.0)]


def _points(contour, roof_type, edge, eave=6.0, rise=3.0, n=600, seed=0):
    from shapely.geometry import Point, Polygon

    rng = np.random.default_rng(seed)
    poly = Polygon(contour)
    lo, hi = np.min(contour, axis=0), np.max(contour, axis=0)
    xy = rng.uniform(lo, hi, (4 * n, 2))
    xy = xy[[poly.contains(Point(p)) for p in xy]][:n]
    z = eave + rise * unit_shape(contour, roof_type, edge, xy) + rng.normal(0, 0.05, len(xy))
    z[:25] += rng.uniform(2, 6, 25)  # chimneys and a tree
    return np.column_stack([xy, z])


def test_unit_shapes_on_the_rectangle():
    xy = np.array([[6.0, 4.0], [0.0, 0.0], [6.0, 0.0], [12.0, 4.0], [2.0, 4.0]])
    assert np.allclose(unit_shape(RECT, "gable", 0, xy), [1, 0, 0, 1, 1])   # ridge along x at y = 4
    assert np.allclose(unit_shape(RECT, "gable", 1, xy), [1, 0, 1, 0, 1 / 3])
    assert np.allclose(unit_shape(RECT, "shed", 0, xy), [0.5, 0, 0, 0.5, 0.5])  # low eave on y = 0
    assert np.allclose(unit_shape(RECT, "hip", 0, xy), [1, 0, 0, 0, 0.5])
    assert np.allclose(unit_shape(RECT, "pyramid", 0, xy), [1, 0, 0, 0, 1 / 3])
    assert inradius(RECT) == pytest.approx(4.0)


@pytest.mark.parametrize("roof_type,edge", [("flat", 0), ("shed", 0), ("shed", 1), ("gable", 0), ("gable", 1),
                                            ("hip", 0), ("pyramid", 0)])
def test_fit_recovers_the_primitive_despite_outliers(roof_type, edge):
    best = fit_roofs(RECT, _points(RECT, roof_type, edge))[0]
    layer = best.program.layers[0]
    assert best.kind.split("@")[0] == roof_type
    assert layer.h == pytest.approx(6.0, abs=0.05)
    if roof_type != "flat":
        assert layer.roof.rise == pytest.approx(3.0, abs=0.08)
        if roof_type == "shed":
            assert layer.roof.edge == edge
        if roof_type == "gable":
            assert layer.roof.edge % 2 == edge % 2  # either edge of the pair orients the same ridge
    assert best.rmse_m < 0.08


def test_non_convex_outline_gets_no_hip_or_pyramid():
    assert not is_convex(ELL) and is_convex(RECT)
    kinds = {f.kind.split("@")[0] for f in fit_roofs(ELL, _points(ELL, "gable", 0))}
    assert "hip" not in kinds and "pyramid" not in kinds and "gable" in kinds
    assert set(orienting_edges(ELL)) <= set(range(len(ELL)))


def test_too_few_or_too_low_points_give_no_candidate():
    assert fit_roofs(RECT, np.zeros((2, 3))) == []
    low = _points(RECT, "flat", 0, eave=0.4)
    assert fit_roofs(RECT, low) == []


def test_shared_columns_equal_the_unit_shapes():
    from arcpro_geo.refine.roof_fit import _shape_columns

    rng = np.random.default_rng(5)
    for c in (RECT, ELL, [(0.0, 0.0), (10.0, 0.0), (13.0, 6.0), (4.0, 9.0), (-1.0, 5.0)]):
        xy = rng.uniform(-1, 13, (200, 2))
        kinds = [("flat", 0), ("shed", 1), ("gable", 2), ("shed", 0)]
        if is_convex(c):
            kinds += [("hip", 0), ("pyramid", 0)]
        F = _shape_columns(np.asarray(c, dtype=float), kinds, xy)
        for j, (t, k) in enumerate(kinds):
            assert np.allclose(F[:, j], unit_shape(c, t, k, xy)), (c, t, k)


def test_inradius_matches_a_linear_programme():
    from scipy.optimize import linprog

    from arcpro_geo.dsl.roofgeom import edge_frames

    rng = np.random.default_rng(3)
    for _ in range(20):
        ang = np.sort(rng.uniform(0, 2 * np.pi, rng.integers(3, 12)))
        c = np.column_stack([np.cos(ang) * rng.uniform(3, 9), np.sin(ang) * rng.uniform(3, 9)])
        from shapely.geometry import MultiPoint
        c = np.asarray(MultiPoint(c).convex_hull.exterior.coords)[:-1][::-1]  # CCW
        if len(c) < 3:
            continue
        from shapely.geometry import Polygon
        if Polygon(c).exterior.is_ccw is False:
            c = c[::-1]
        a, n = edge_frames(c)
        res = linprog([0, 0, -1], A_ub=np.column_stack([-n, np.ones(len(n))]), b_ub=-np.einsum("ek,ek->e", n, a),
                      bounds=[(None, None), (None, None), (0, None)], method="highs")
        assert inradius(c) == pytest.approx(res.x[2], rel=1e-7, abs=1e-9)


@pytest.mark.parametrize("roof_type,edge,run", [("shed", 0, 8.0), ("shed", 1, 12.0), ("gable", 0, 4.0),
                                                 ("gable", 1, 6.0), ("hip", 0, 4.0), ("pyramid", 0, 4.0)])
def test_roof_run_is_where_the_shape_rises_from_0_to_1(roof_type, edge, run):
    from arcpro_geo.dsl.roofgeom import roof_run

    assert roof_run(np.array(RECT), roof_type, edge) == pytest.approx(run)
    assert roof_run(np.array(RECT), "flat", 0) == float("inf")


def test_a_roof_steeper_than_a_mansard_is_not_a_candidate():
    """A shed of 9 m over a 2 m deep annex (77 degrees) is a wall seen as heights, never a fitted
    roof; the same shed at 45 degrees is one."""
    from arcpro_geo.refine.roof_fit import MAX_PITCH_DEG

    annex = [(0.0, 0.0), (8.0, 0.0), (8.0, 2.0), (0.0, 2.0)]
    steep = fit_roofs(annex, _points(annex, "shed", 0, eave=2.0, rise=9.0, n=300))
    assert steep and all(f.kind != "shed@0" and f.kind != "shed@2" for f in steep)
    assert math.degrees(math.atan(9.0 / 2.0)) > MAX_PITCH_DEG
    ok = fit_roofs(annex, _points(annex, "shed", 0, eave=2.0, rise=2.0, n=300))
    assert ok[0].kind == "shed@0" and ok[0].program.layers[0].roof.rise == pytest.approx(2.0, abs=0.1)


@pytest.mark.parametrize("outline", [RECT, ELL])
@pytest.mark.parametrize("roof_type,edge", [("flat", 0), ("shed", 0), ("gable", 1), ("hip", 0), ("pyramid", 0)])
def test_best_roof_fit_is_the_first_of_fit_roofs(outline, roof_type, edge):
    """The parts fit's fast path builds only the winner: it must be exactly what the full list
    puts first (same kind, eave, rise, RMSE and shape), on convex and concave outlines."""
    from arcpro_geo.refine.roof_fit import best_roof_fit

    if roof_type in ("hip", "pyramid") and outline is ELL:
        roof_type = "gable"
    pts = _points(outline, roof_type, edge)
    pts[::7, 2] += 0.4  # some noise, so the trimming has work to do
    full = fit_roofs(outline, pts, keep_shape=True)
    best = best_roof_fit(outline, pts, keep_shape=True)
    assert full and best is not None
    assert best.kind == full[0].kind and best.rmse_m == full[0].rmse_m
    assert best.program == full[0].program
    assert (best.shape is None) == (full[0].shape is None)
    if best.shape is not None:
        assert np.array_equal(best.shape, full[0].shape)
    assert best_roof_fit(outline, np.zeros((2, 3))) is None


# --- the fast paths against their plain versions (the same values, to the bit) -------------------

def _plain_orienting_edges(contour):
    """orienting_edges as first written: shapely's minimum rectangle, one direction at a time."""
    from shapely.geometry import Polygon

    from arcpro_geo.refine.roof_fit import AXIS_TOL_DEG

    c = np.asarray(contour, dtype=np.float64)
    rect = np.asarray(Polygon(c).minimum_rotated_rectangle.exterior.coords)[:4]
    ax = rect[1] - rect[0]
    base = math.atan2(ax[1], ax[0])
    d = np.roll(c, -1, axis=0) - c
    length = np.linalg.norm(d, axis=1)
    ang = np.arctan2(d[:, 1], d[:, 0])
    out = []
    for k in range(4):
        target = base + k * math.pi / 2
        diff = np.abs((ang - target + math.pi) % (2 * math.pi) - math.pi)
        ok = np.nonzero(diff <= math.radians(AXIS_TOL_DEG))[0]
        if len(ok):
            out.append(int(ok[np.argmax(length[ok])]))
    return sorted(set(out))


def _plain_trimmed_lsq(z, F, pitched):
    """_trimmed_lsq as first written: 0/1 float weights in every round."""
    from arcpro_geo.refine.roof_fit import TRIM_KEEP, TRIM_ROUNDS

    n_pts, n_cols = F.shape
    Ft = np.ascontiguousarray(F.T)
    w = np.ones((n_cols, n_pts))
    n_keep = max(int(math.ceil(TRIM_KEEP * n_pts)), 1)
    for _ in range(TRIM_ROUNDS + 1):
        n = w.sum(1)
        wF = w * Ft
        sf, sz = wF.sum(1), w @ z
        sff, sfz = np.einsum("kn,kn->k", wF, Ft), wF @ z
        det = n * sff - sf * sf
        ok = pitched & (np.abs(det) > 1e-12 * np.maximum(n * sff, 1e-300))
        r = np.where(ok, (n * sfz - sf * sz) / np.where(ok, det, 1.0), 0.0)
        e = np.where(ok, (sz - r * sf) / np.maximum(n, 1), sz / np.maximum(n, 1))
        res = np.abs(z[None, :] - (e[:, None] + r[:, None] * Ft))
        thr = np.partition(res, n_keep - 1, axis=1)[:, n_keep - 1]
        w = (res <= thr[:, None]).astype(np.float64)
    rmse = np.sqrt(np.einsum("kn,kn->k", w, res * res) / np.maximum(w.sum(1), 1))
    return e, r, rmse


def _random_outlines(rng, count):
    """Star-shaped outlines (convex and not), rectangles turned by any angle, and skewed quads, in
    CRS-like coordinates and small ones."""
    out = []
    for i in range(count):
        n = int(rng.integers(4, 11))
        if i % 3 == 0:
            w, h, a = rng.uniform(4, 20), rng.uniform(3, 12), rng.uniform(0, 2 * np.pi)
            c = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=float)
            rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            c = c @ rot.T
        else:
            ang = np.sort(rng.uniform(0, 2 * np.pi, n))
            c = np.column_stack([np.cos(ang), np.sin(ang)]) * rng.uniform(3, 12, (n, 1))
        out.append(c + (rng.uniform(-50, 50, 2) if i % 2 else 0.0))
    return out


def test_orienting_edges_equal_the_plain_version():
    rng = np.random.default_rng(11)
    for c in _random_outlines(rng, 300) + [np.asarray(RECT), np.asarray(ELL)]:
        assert orienting_edges(c) == _plain_orienting_edges(c), c.tolist()


def test_trimmed_lsq_equals_the_plain_version_to_the_bit():
    from arcpro_geo.refine.roof_fit import _trimmed_lsq

    rng = np.random.default_rng(12)
    for n in (3, 4, 9, 10, 57, 400, 1500):
        k = int(rng.integers(1, 12))
        F = np.clip(rng.uniform(-0.2, 1.2, (n, k)), 0, 1)
        F[:, 0] = 0.0  # the flat column
        z = 5 + 3 * F[:, min(1, k - 1)] + rng.normal(0, 0.1, n)
        z[: max(n // 10, 1)] += rng.uniform(1, 5, max(n // 10, 1))  # outliers to trim
        pitched = np.arange(k) > 0
        for got, want in zip(_trimmed_lsq(z, F, pitched), _plain_trimmed_lsq(z, F, pitched)):
            assert np.array_equal(got, want, equal_nan=True), n


def test_ring_neighbours_and_triples_equal_numpy_and_itertools():
    from itertools import combinations

    from arcpro_geo.dsl.rings import next_rows, prev_rows
    from arcpro_geo.dsl.roofgeom import _triples

    a = np.arange(14.0).reshape(7, 2)
    assert np.array_equal(next_rows(a), np.roll(a, -1, axis=0))
    assert np.array_equal(prev_rows(a), np.roll(a, 1, axis=0))
    assert np.array_equal(next_rows(a[:, 0]), np.roll(a[:, 0], -1))
    for n in range(3, 12):
        assert _triples(n).tolist() == [list(t) for t in combinations(range(n), 3)]
