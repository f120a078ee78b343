"""Several roofed parts on one footprint: cuts only where the roof changes."""
import numpy as np
import pytest

from arcpro_geo.refine.parts_fit import fit_parts
from arcpro_geo.dsl.roofgeom import unit_shape

RECT = ((0.0, 0.0), (24.0, 0.0), (24.0, 9.0), (0.0, 9.0))
LEFT = ((0.0, 0.0), (12.0, 0.0), (12.0, 9.0), (0.0, 9.0))
RIGHT = ((12.0, 0.0), (24.0, 0.0), (24.0, 9.0), (12.0, 9.0))


def _pts(parts, n=1500, seed=0, noise=0.05):
    rng = np.random.default_rng(seed)
    xy = rng.uniform([0, 0], [24, 9], (n, 2))
    z = np.empty(n)
    for (x0, x1), eave, roof, rise, edge in parts:
        m = (xy[:, 0] >= x0) & (xy[:, 0] < x1)
        c = ((x0, 0.0), (x1, 0.0), (x1, 9.0), (x0, 9.0))
        z[m] = eave + rise * unit_shape(c, roof, edge, xy[m])
    z += rng.normal(0, noise, n)
    z[:30] += rng.uniform(1.5, 4, 30)  # chimneys
    return np.column_stack([xy, z])


def test_one_roof_stays_one_part():
    pts = _pts([((0, 24), 6.0, "gable", 3.0, 0)])
    fit = fit_parts(RECT, pts)
    assert fit.parts == 1 and fit.kinds[0].startswith("gable")
    layer = fit.program.layers[0]
    assert layer.h == pytest.approx(6.0, abs=0.05) and layer.roof.rise == pytest.approx(3.0, abs=0.1)


def test_two_houses_under_one_footprint_are_split_at_the_party_wall():
    pts = _pts([((0, 12), 6.0, "gable", 3.0, 0), ((12, 24), 9.0, "shed", 2.0, 0)])
    fit = fit_parts(RECT, pts)
    assert fit.parts == 2
    by_x = sorted(fit.program.layers, key=lambda l: min(x for x, _ in l.contour))
    assert by_x[0].roof.type == "gable" and by_x[1].roof.type == "shed"
    assert by_x[0].h == pytest.approx(6.0, abs=0.1) and by_x[1].h == pytest.approx(9.0, abs=0.1)
    assert max(x for x, _ in by_x[0].contour) == pytest.approx(12.0, abs=24 * 0.1 + 1e-9)
    from arcpro_geo.dsl import check_program
    check_program(fit.program)


def test_too_few_points_give_no_fit_and_max_parts_is_respected():
    assert fit_parts(RECT, np.zeros((2, 3))) is None
    pts = _pts([((0, 8), 5.0, "flat", 0.0, 0), ((8, 16), 9.0, "flat", 0.0, 0), ((16, 24), 13.0, "flat", 0.0, 0)], n=3000)
    assert fit_parts(RECT, pts, max_parts=2).parts == 2
    assert fit_parts(RECT, pts, max_parts=4).parts >= 3


def test_ranking_cuts_on_a_subset_finds_the_same_parts():
    """The cut search on an even subset of the points (the default for dense roofs) gives the same
    parts as the search on all of them, each refitted on every point; a subset as large as the
    points is the plain search exactly."""
    pts = _pts([((0, 8), 5.0, "flat", 0.0, 0), ((8, 16), 9.0, "gable", 2.5, 0),
                ((16, 24), 13.0, "shed", 1.5, 0)], n=6000, seed=4)
    plain = fit_parts(RECT, pts, search_points=None)
    for n in (1500, 800):
        fast = fit_parts(RECT, pts, search_points=n)
        assert fast.parts == plain.parts == 3 and fast.kinds == plain.kinds
        assert fast.program == plain.program
        assert fast.cost == pytest.approx(plain.cost)
    assert fit_parts(RECT, pts, search_points=len(pts)) == plain


def _sparse(parts, n, seed, noise=0.05):
    """``n`` points (a sparse airborne scan: 40 points on 216 m2 is 0.2 points/m2), 5 % chimneys."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform([0, 0], [24, 9], (n, 2))
    z = np.empty(n)
    for (x0, x1), eave, roof, rise, edge in parts:
        m = (xy[:, 0] >= x0) & (xy[:, 0] < x1)
        z[m] = eave + rise * unit_shape(((x0, 0.0), (x1, 0.0), (x1, 9.0), (x0, 9.0)), roof, edge, xy[m])
    z += rng.normal(0, noise, n)
    z[: n // 20] += rng.uniform(1.5, 4, n // 20)
    return np.column_stack([xy, z])


def test_sparse_points_split_two_houses_and_keep_one_roof_whole():
    """A few points per part are enough to see a party wall (parts need 3 points, not 25), while a
    single roof fitted to within its noise is not cut to fit the noise (the noise floor): over 20
    scans of 40 points, the one gable always stays one part and the two houses are found as
    exactly two parts nearly always (without the floor, further cuts fit the noise in 12 of 20)."""
    one = [fit_parts(RECT, _sparse([((0, 24), 6.0, "gable", 3.0, 0)], 40, s)) for s in range(20)]
    assert all(f.parts == 1 and f.kinds[0].startswith("gable") for f in one)
    two = [fit_parts(RECT, _sparse([((0, 12), 6.0, "gable", 3.0, 0), ((12, 24), 9.0, "shed", 2.0, 0)], 40, s))
           for s in range(20)]
    assert all(f.parts >= 2 for f in two)
    assert sum(f.parts == 2 for f in two) >= 14
