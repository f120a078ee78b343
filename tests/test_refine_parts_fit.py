"""Several roofed parts on one footprint: cuts only where the roof changes."""
import numpy as np
import pytest
from shapely.geometry import Polygon

from needs import delft_tiles, needs_shared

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


def _count_fits(monkeypatch) -> dict:
    """Count the parts fit's single-roof fits from here on: ``{"n": ...}``, reset by the caller."""
    import arcpro_geo.refine.parts_fit as pf

    fits = {"n": 0}
    fit_part = pf._fit_part

    def counted(*a):
        fits["n"] += 1
        return fit_part(*a)

    monkeypatch.setattr(pf, "_fit_part", counted)
    return fits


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
    """The cut search on an even subset of the points (the default for dense roofs) finds the same
    parts as the search on all of them, each refitted on every point: the same roofs, party walls
    where the points place them to within a cut position's bin (the two searches may take the cuts
    in another order, and a step is placed by the points each sees), the same cost to 1 %; a subset
    as large as the points is the plain search exactly."""
    from arcpro_geo.refine.parts_fit import STEP_BIN_M

    pts = _pts([((0, 8), 5.0, "flat", 0.0, 0), ((8, 16), 9.0, "gable", 2.5, 0),
                ((16, 24), 13.0, "shed", 1.5, 0)], n=6000, seed=4)
    plain = fit_parts(RECT, pts, search_points=None)

    def parts(fit):
        return sorted((min(x for x, _ in l.contour), max(x for x, _ in l.contour), l.roof and l.roof.type,
                       round(l.h, 1)) for l in fit.program.layers)

    for n in (1500, 800):
        fast = fit_parts(RECT, pts, search_points=n)
        assert fast.parts == plain.parts == 3 and sorted(fast.kinds) == sorted(plain.kinds)
        for a, b in zip(parts(fast), parts(plain)):
            assert a[2:] == b[2:] and abs(a[0] - b[0]) <= STEP_BIN_M / 2 and abs(a[1] - b[1]) <= STEP_BIN_M / 2
        assert fast.cost == pytest.approx(plain.cost, rel=0.01)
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


@needs_shared("delft")
def test_stepped_delft_buildings_are_cut_where_a_tight_outlier_threshold_saw_nothing(monkeypatch):
    """Real AHN3 buildings whose parts differ by storeys: with the outlier threshold at 0.6 m and
    the fixed cut positions only, every residual of one roof saturates and no cut pays; the default
    threshold (a residual of a metre is structure, not clutter) finds the parts, and the fit to the
    points improves by a third or more."""
    import arcpro_geo.refine.parts_fit as pf

    from arcpro_geo.compiler import compile_program
    from arcpro_geo.metrics.fit import point_fit
    from arcpro_geo.refine.outline import simplify_outline
    from arcpro_geo.refine.parts_fit import TAU_M
    import shapely.affinity

    tiles = delft_tiles("b31bd3852", "b31bbb1ca", "b31bcc27a")
    for t in tiles:
        pts = t.xyz_local.astype(np.float64)
        ring = simplify_outline(shapely.affinity.translate(t.footprint.polygon, -t.origin[0], -t.origin[1]))
        assert TAU_M > 0.6
        default = fit_parts(ring, pts)
        with monkeypatch.context() as m:
            m.setattr(pf, "STEP_JUMP_M", float("inf"))  # the cuts of that time: no steps, no corner boxes
            m.setattr(pf, "BOX_CANDIDATES", 0)
            for name, value in (("MIN_GAIN", 0.15), ("NOISE_FLOOR_M", 0.1), ("MIN_PART_AREA_M2", 4.0),
                                ("MIN_PART_WIDTH_M", 1.0)):  # and that time's gains and smallest parts
                m.setattr(pf, name, value)
            fixed = fit_parts(ring, pts, tau=0.6)
        rmse = [point_fit(pts, compile_program(f.program)).rmse_m for f in (fixed, default)]
        assert fixed.parts == 1 and default.parts >= 3, (t.id, fixed.kinds, default.kinds)
        assert rmse[1] < 0.65 * rmse[0], (t.id, rmse)


def test_a_lit_facade_is_not_fitted_as_a_low_roof(monkeypatch):
    """A tilted scan puts points on the walls it faces. As heights they look like a low roof
    along the wall and tilt the roof towards it (or, given room, a cut isolates them as a low part
    of their own); the facade points (under a higher point close by) are left out of the height
    fit, so a flat house stays one flat part at its roof's height."""
    import arcpro_geo.refine.parts_fit as pf
    from arcpro_geo.refine.parts_fit import facade_points

    rng = np.random.default_rng(5)
    roof = np.column_stack([rng.uniform([0.1, 0.1], [23.9, 8.9], (900, 2)), 6.0 + rng.normal(0, 0.05, 900)])
    wall = np.column_stack([rng.uniform(0.02, 0.3, 150), rng.uniform(0.3, 8.7, 150), rng.uniform(0.5, 5.5, 150)])
    pts = np.vstack([roof, wall])
    flagged = facade_points(pts)
    low = wall[:, 2] < 6.0 - pf.FACADE_DROP_M - 0.1  # the top of the wall is within the drop of the roof
    assert flagged[900:][low].all() and flagged[:900].mean() < 0.01
    fit = fit_parts(RECT, pts)
    assert fit.parts == 1 and fit.kinds == ("flat",) and fit.program.layers[0].h == pytest.approx(6.0, abs=0.05)
    monkeypatch.setattr(pf, "facade_points", lambda p: np.zeros(len(p), dtype=bool))
    plain = fit_parts(RECT, pts)  # what the facade did before: a tilted roof
    assert plain.kinds != ("flat",) or abs(plain.program.layers[0].h - 6.0) > 0.1


def test_step_positions_find_a_party_wall_between_the_fixed_shares():
    from arcpro_geo.refine.parts_fit import step_positions

    for n, tol in ((600, 0.1), (80, 1.0)):  # ~2.5 and ~0.3 points/m2
        rng = np.random.default_rng(n)
        xy = rng.uniform([0, 0], [30, 8], (n, 2))
        z = np.where(xy[:, 0] < 10.5, 8.0, 12.0) + rng.normal(0, 0.05, n)
        (at,) = step_positions(xy[:, 0], z, 0.0, 30.0)
        assert at * 30 == pytest.approx(10.5, abs=tol)
    flat = rng.normal(8.0, 0.05, 600)
    assert step_positions(rng.uniform(0, 30, 600), flat, 0.0, 30.0) == []


def test_a_cut_lands_on_the_step_not_on_the_nearest_fixed_share(monkeypatch):
    import arcpro_geo.refine.parts_fit as pf

    rng = np.random.default_rng(0)
    xy = rng.uniform([0, 0], [30, 8], (600, 2))
    pts = np.column_stack([xy, np.where(xy[:, 0] < 10.5, 8.0, 12.0) + rng.normal(0, 0.05, 600)])
    ring = ((0.0, 0.0), (30.0, 0.0), (30.0, 8.0), (0.0, 8.0))

    def wall(fit):
        assert fit.parts == 2
        return max(x for x, _ in fit.program.layers[0].contour)

    with_steps = fit_parts(ring, pts)
    assert wall(with_steps) == pytest.approx(10.5, abs=0.1)
    assert [layer.h for layer in with_steps.program.layers] == [pytest.approx(8.0, abs=0.05), pytest.approx(12.0, abs=0.05)]
    monkeypatch.setattr(pf, "STEP_JUMP_M", float("inf"))  # the fixed shares only: 9 m (0.3) is the nearest
    monkeypatch.setattr(pf, "BOX_CANDIDATES", 0)
    without = fit_parts(ring, pts)
    assert wall(without) == pytest.approx(9.0, abs=1e-6) and without.cost > 5 * with_steps.cost


def test_parts_of_one_level_get_one_height():
    """Touching parts whose heights differ by less than the points' noise are levelled (weighted by
    their points): a sliver wall a fraction of a millimetre high between them is a collapsed face
    once the city file rounds it (val3dity 104)."""
    from arcpro_geo.refine.parts_fit import LEVEL_TOL_M, level_heights

    assert level_heights([10.0, 10.0002, 14.0], [100, 300, 50]) == [pytest.approx(10.00015)] * 2 + [14.0]
    assert level_heights([10.0, 10.0 + 2 * LEVEL_TOL_M], [1, 1]) == [10.0, 10.0 + 2 * LEVEL_TOL_M]
    rng = np.random.default_rng(1)
    xy = rng.uniform([0, 0], [30, 8], (900, 2))
    # a tall middle block between two wings whose roofs are the same height (to 0.2 mm)
    z = np.where((xy[:, 0] > 10) & (xy[:, 0] < 20), 16.0, np.where(xy[:, 0] <= 10, 10.0, 10.0002))
    fit = fit_parts(((0.0, 0.0), (30.0, 0.0), (30.0, 8.0), (0.0, 8.0)), np.column_stack([xy, z + rng.normal(0, 0.01, 900)]))
    hs = sorted(layer.h for layer in fit.program.layers)
    # the two wings (and any piece of one a further cut leaves) one height, the block its own
    assert fit.parts >= 3 and len(set(hs)) == 2 and hs[0] == pytest.approx(10.0, abs=0.01)
    assert hs[-1] == pytest.approx(16.0, abs=0.01)


def test_a_cut_through_a_corner_leaves_no_repeated_vertex():
    from shapely.geometry import Polygon

    from arcpro_geo.refine.parts_fit import _as_ring

    ell = Polygon([(0, 0), (10, 0), (10, 4), (4, 4), (4 + 1e-9, 4 + 1e-9), (4, 10), (0, 10)])
    ring = _as_ring(ell)
    assert len(ring) == 6 and all(np.hypot(*np.subtract(ring[k], ring[k - 1])) > 1e-3 for k in range(len(ring)))


def test_a_split_that_pinches_a_part_is_not_taken():
    """A corner box whose corner landed 0.4 mm from a corner of a slightly skewed Delft outline left
    the other part as two pieces joined by a neck of 0.4 mm (val3dity snaps the two vertices: 104
    RING_SELF_INTERSECTION). Such a part is refused; one that merely has a narrow part is not."""
    from shapely.geometry import Polygon

    from arcpro_geo.compiler.surfacecheck import pinched
    from arcpro_geo.refine.parts_fit import NECK_M, _as_ring

    # the part of Delft building b31bc9c62 that the box left (BGT coordinates, m)
    part = [(84917.28141908372, 447579.74295084854), (84917.966, 447578.805), (84920.853, 447580.917),
            (84922.96, 447577.999), (84923.83551483657, 447578.63108242606), (84921.72888861124, 447581.54929463373),
            (84920.85334643135, 447580.9172500851), (84920.17596793141, 447581.8555912982)]
    assert Polygon(part).is_valid  # shapely sees a valid polygon: the neck is 0.4 mm wide, not zero
    assert pinched(part, NECK_M) and _as_ring(Polygon(part)) is None
    square = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0)]
    notch = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (2.0, 0.5 * NECK_M), (0.0, 4.0)]  # a V cut nearly to the far edge
    wide = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (2.0, 2 * NECK_M), (0.0, 4.0)]
    assert not pinched(square, NECK_M) and pinched(notch, NECK_M) and not pinched(wide, NECK_M)
    assert _as_ring(Polygon(wide)) is not None


def test_an_outline_that_comes_close_to_itself_may_still_be_split():
    """Cadastral outlines often come within a fraction of a millimetre of themselves (many of Den
    Haag's ground outlines do). Refusing every split of such a part refused most of their roofs'
    splits; only a neck the split makes is refused: a side may come as close to itself as the
    outline did, not closer."""
    from shapely.geometry import Polygon

    from arcpro_geo.compiler.surfacecheck import clearance
    from arcpro_geo.refine.parts_fit import NECK_M, _as_ring, _halves, split_neck

    # a 20 x 8 m outline with a slot cut in from the top that ends 0.3 mm short of the bottom edge
    outline = [(0.0, 0.0), (20.0, 0.0), (20.0, 8.0), (15.1, 8.0), (15.0, 0.0003), (14.9, 8.0), (0.0, 8.0)]
    assert abs(clearance(outline) - 0.0003) < 1e-9 and _as_ring(Polygon(outline)) is None
    neck = split_neck(outline)
    assert 0.0002 < neck < 0.0003
    # a cut at x = 6, away from the slot: the right side keeps the slot's neck and is taken
    left, right = _halves(Polygon(outline), np.zeros(2), np.array([1.0, 0.0]), 6.0)
    sides = [_as_ring(left, neck), _as_ring(right, neck)]
    assert all(s is not None for s in sides)
    assert min(clearance(s) for s in sides) == clearance(outline)
    # a cut that makes a neck of its own, 0.1 mm from the slot's tip, is refused
    left, right = _halves(Polygon(outline), np.zeros(2), np.array([1.0, 0.0]), 15.0001)
    assert _as_ring(left, neck) is None or _as_ring(right, neck) is None
    # an outline clear of itself keeps the full rule
    assert split_neck([(0.0, 0.0), (20.0, 0.0), (20.0, 8.0), (0.0, 8.0)]) == NECK_M


def test_a_shed_rising_to_its_neighbours_eave_meets_it_exactly(val3dity, tmp_path, caplog):
    """Five fitted parts of a demo building (corner boxes on): a shed's high side rose to 0.42 mm
    below the eave of the taller part beside it. The wall strip between them, 0.42 mm high, was
    rounded away in the city file and left a folded face (val3dity 204). The levelling moves a
    shed's high eave to a wall height within ``LEVEL_TOL_M`` (and high eaves within it of each
    other to one height); the levelled program is a valid solid."""
    import json
    from dataclasses import replace
    from pathlib import Path

    from arcpro_geo.dsl import Program, program_from_json
    from arcpro_geo.refine.parts_fit import LEVEL_TOL_M, level_layers
    from test_compiler_stitch import assert_stitched_valid_solids

    prog = program_from_json(json.loads((Path(__file__).parent / "fixtures" / "demo_box_t_junction.json").read_text()))
    by = {l.name: l for l in prog.layers}
    assert 0 < by["L1"].h - (by["L3"].h + by["L3"].roof.rise) < 1e-3
    levelled = level_layers(prog.layers, [1] * len(prog.layers))
    out = {l.name: l for l in levelled}
    assert out["L3"].h == by["L3"].h and out["L3"].h + out["L3"].roof.rise == pytest.approx(by["L1"].h, abs=1e-12)
    # L1's and L2's high sides meet along their shared edge 3.5 cm apart: one height, their mean
    assert out["L1"].h + out["L1"].roof.rise == pytest.approx(out["L2"].h + out["L2"].roof.rise, abs=1e-12)
    assert [l.h for l in levelled] == [l.h for l in prog.layers]  # the wall heights were apart already
    # a high eave farther than the tolerance from every other height keeps its rise
    lone = replace(by["L3"], roof=replace(by["L3"].roof, rise=by["L3"].roof.rise - 3 * LEVEL_TOL_M))
    assert level_layers([by["L1"], lone, by["L4"]], [1, 1, 1])[1] == lone
    assert_stitched_valid_solids([Program(prog.ground_z, levelled)], val3dity, tmp_path, caplog)


def test_the_search_keeps_its_earlier_steps():
    pts = _pts([((0, 12), 6.0, "gable", 3.0, 0), ((12, 24), 9.0, "shed", 2.0, 0)])
    fit = fit_parts(RECT, pts)
    assert fit.parts >= 2 and len(fit.earlier) == fit.parts - 1
    assert [len(p.layers) for p in fit.earlier] == list(range(fit.parts - 1, 0, -1))


def test_a_lower_wing_in_a_corner_is_one_box_not_two_cuts(monkeypatch):
    """A lower wing in one corner of the footprint: no straight cut separates it, two would (and
    leave the main roof in two pieces). The corner box cuts it out as one part; the L-shaped rest
    keeps one roof, and the program compiles into one valid solid."""
    import arcpro_geo.refine.parts_fit as pf
    from arcpro_geo.compiler import compile_program, expected_volume

    monkeypatch.setattr(pf, "BOX_CANDIDATES", 2)
    rng = np.random.default_rng(4)
    xy = rng.uniform([0, 0], [20, 12], (2000, 2))
    in_wing = (xy[:, 0] > 12) & (xy[:, 1] < 5)
    pts = np.column_stack([xy, np.where(in_wing, 4.0, 10.0) + rng.normal(0, 0.05, len(xy))])
    ring = ((0.0, 0.0), (20.0, 0.0), (20.0, 12.0), (0.0, 12.0))
    fit = fit_parts(ring, pts)
    assert fit.parts == 2, fit.kinds
    wing = Polygon([(12, 0), (20, 0), (20, 5), (12, 5)])
    low = min(fit.program.layers, key=lambda l: l.h)
    got = Polygon(low.contour)
    assert got.intersection(wing).area / got.union(wing).area > 0.95
    assert sorted(l.h for l in fit.program.layers) == [pytest.approx(4.0, abs=0.05), pytest.approx(10.0, abs=0.05)]
    model = compile_program(fit.program)
    assert model.volume == pytest.approx(expected_volume(model.program), rel=1e-9)
    monkeypatch.setattr(pf, "BOX_CANDIDATES", 0)
    assert fit_parts(ring, pts).parts == 3  # straight cuts only: the wing, and the main roof in two


def test_the_ablations_last_row_is_the_shipped_default():
    """benchmarks/roof_fit_ablation.py adds one rule per row; its last row must be what a run
    uses, or the published table measures something else."""
    import importlib.util
    import sys
    from pathlib import Path

    import arcpro_geo.processing.modelpass as mp
    import arcpro_geo.refine.parts_fit as pf
    import arcpro_geo.refine.roof_fit as rf
    from arcpro_geo.processing.options import RunOptions

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "roof_fit_ablation.py"
    spec = importlib.util.spec_from_file_location("roof_fit_ablation", path)
    bench = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    try:
        spec.loader.exec_module(bench)
    finally:
        sys.path.remove(str(path.parent))
    cfg = {}
    for name, change in bench.STEPS:
        cfg.update(change)
        if name.endswith("(default)"):
            break
    else:
        raise AssertionError("no row is marked (default)")
    for key, value in cfg.items():
        if key == "MAX_PITCH_DEG":
            assert rf.MAX_PITCH_DEG == value
        elif key.isupper():
            assert getattr(pf, key) == value, key
    assert cfg["min_fit_points"] == mp.MIN_FIT_POINTS and cfg["flats_variant"] == mp.FLATS_VARIANT
    assert cfg["max_parts"] == RunOptions.__dataclass_fields__["roof_fit_parts"].default


def test_cut_ranking_puts_the_step_first_and_all_candidates_equal_the_plain_search(monkeypatch):
    """The straight cuts' ranking from prefix sums (``CUT_CANDIDATES``): the cut at a party wall
    explains most of one roof's residuals; fitting only the best few finds the same two houses,
    and with as many candidates as there are cuts the search is the plain one."""
    import arcpro_geo.refine.parts_fit as pf
    from arcpro_geo.refine.parts_fit import _fit_part, cut_gains

    pts = _pts([((0, 12), 6.0, "gable", 3.0, 0), ((12, 24), 9.0, "shed", 2.0, 0)])
    whole = _fit_part(RECT, pts, np.ones(len(pts), dtype=bool), 1.0)
    at = [3.0, 6.0, 9.0, 12.0, 15.0, 18.0, 21.0]
    gains = cut_gains(whole, pts, np.arange(len(pts)), np.zeros(2), [(np.array([1.0, 0.0]), a) for a in at])
    assert at[int(np.argmax(gains))] == 12.0
    plain = fit_parts(RECT, pts)
    monkeypatch.setattr(pf, "CUT_CANDIDATES", 4)
    ranked = fit_parts(RECT, pts)
    assert ranked.parts == plain.parts == 2 and ranked.program == plain.program
    monkeypatch.setattr(pf, "CUT_CANDIDATES", 100)
    assert fit_parts(RECT, pts).program == plain.program


@needs_shared("delft")
def test_a_cut_whose_larger_side_alone_costs_too_much_is_not_fitted_further(monkeypatch):
    """The cut search makes and fits a cut's larger side first and neither makes nor fits the other
    where that side's cost alone already reaches the best split so far (costs are never
    negative). The search finds exactly what fitting both sides of every cut finds, on synthetic
    terraces and on stepped and plain Delft buildings, with fewer single-roof fits."""
    import shapely.affinity

    import arcpro_geo.refine.parts_fit as pf
    from arcpro_geo.refine.outline import simplify_outline

    def plain_pair(r1, r2, m1, m2, pts, tau, limit):  # both sides made and fitted, always
        r1, r2 = (r() if callable(r) else r for r in (r1, r2))
        if r1 is None or r2 is None:
            return None
        p1, p2 = pf._fit_part(r1, pts, m1, tau), pf._fit_part(r2, pts, m2, tau)
        if p1 is None or p2 is None or p1.cost + p2.cost >= limit:
            return None
        return p1, p2

    fits = _count_fits(monkeypatch)
    cases = [(RECT, _pts([((0, 8), 5.0, "flat", 0.0, 0), ((8, 16), 9.0, "gable", 2.5, 0),
                          ((16, 24), 13.0, "shed", 1.5, 0)], n=6000, seed=4)),
             (RECT, _pts([((0, 12), 6.0, "gable", 3.0, 0), ((12, 24), 9.0, "shed", 2.0, 0)]))]
    for t in delft_tiles("b31bd3852", "b31bbb1ca", "b31bcc27a"):
        cases.append((simplify_outline(shapely.affinity.translate(t.footprint.polygon, -t.origin[0], -t.origin[1])),
                      t.xyz_local.astype(np.float64)))
    counts = []
    for ring, pts in cases:
        fits["n"] = 0
        fast = fit_parts(ring, pts)
        n_fast = fits["n"]
        with monkeypatch.context() as m:
            m.setattr(pf, "_fit_pair", plain_pair)
            fits["n"] = 0
            plain = fit_parts(ring, pts)
        assert fast == plain
        counts.append((n_fast, fits["n"]))
    assert all(a <= b for a, b in counts) and sum(a for a, _ in counts) < 0.9 * sum(b for _, b in counts), counts


@pytest.mark.parametrize("n", [800, 3000])
def test_a_part_within_the_noise_floor_tries_no_cut(monkeypatch, n):
    """Where one roof explains a part's points to within NOISE_FLOOR_M, a split would have to cost
    less than nothing: the search tries no cut (one fit of the whole outline, and one of its
    search subset where there are more than SEARCH_POINTS points) and finds what trying every cut
    finds."""
    import arcpro_geo.refine.parts_fit as pf

    rng = np.random.default_rng(7)
    xy = rng.uniform([0, 0], [24, 9], (n, 2))
    z = 6.0 + 3.0 * unit_shape(RECT, "gable", 0, xy) + rng.normal(0, 0.03, n)  # no chimney: all noise
    pts = np.column_stack([xy, z])
    fits = _count_fits(monkeypatch)
    fast = fit_parts(RECT, pts)
    n_fast = fits["n"]
    required = pf._required
    with monkeypatch.context() as m:  # the plain search: every cut tried, against a limit above zero
        m.setattr(pf, "_required", lambda cost, k: max(required(cost, k), 1e-12))
        fits["n"] = 0
        plain = fit_parts(RECT, pts)
    assert fast == plain and fast.parts == 1
    assert n_fast == (1 if n <= pf.SEARCH_POINTS else 2) and fits["n"] >= n_fast + 10


def test_first_falls_back_on_the_earlier_steps_in_order():
    """Where the compiler refuses the parts, the step before is taken, then the one before that."""
    pts = _pts([((0, 8), 5.0, "flat", 0.0, 0), ((8, 16), 9.0, "gable", 2.5, 0), ((16, 24), 13.0, "shed", 1.5, 0)],
               n=6000, seed=4)
    fit = fit_parts(RECT, pts)
    assert fit.parts >= 3 and len(fit.earlier) == fit.parts - 1
    tried = []

    def refuse_more_than(k):
        def attempt(program):
            tried.append(len(program.layers))
            return program if len(program.layers) <= k else None
        return attempt

    assert fit.first(refuse_more_than(99)) is fit.program and tried == [fit.parts]
    tried.clear()
    assert fit.first(refuse_more_than(1)) is fit.earlier[-1] and tried == list(range(fit.parts, 0, -1))
    tried.clear()
    assert fit.first(refuse_more_than(0)) is None and tried == list(range(fit.parts, 0, -1))
