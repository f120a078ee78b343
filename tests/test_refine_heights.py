"""The height refit: a decoded program's eave heights and roof rises fitted to the points each
layer shows from above, its structure kept; in the model pass the refitted program is kept only
where it fits the building's points better than the decoded heights."""
from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from arcpro_geo.dsl import Layer, Program, Roof
from arcpro_geo.dsl.roofgeom import unit_shape
from arcpro_geo.refine.heights import MIN_LAYER_H_M, exposed_regions, refit_heights

ROOT = ((0.0, 0.0), (12.0, 0.0), (12.0, 8.0), (0.0, 8.0))
WING = ((7.0, 1.0), (11.0, 1.0), (11.0, 7.0), (7.0, 7.0))


def _sample(contour, n, rng):
    poly = Polygon(contour)
    lo, hi = np.min(contour, axis=0), np.max(contour, axis=0)
    xy = rng.uniform(lo, hi, (4 * n, 2))
    return xy[shapely.contains_xy(poly, xy[:, 0], xy[:, 1])][:n]


def _surface_points(program: Program, n=1500, seed=0, noise=0.03, outliers=0):
    """Points on the program's roofs as seen from above (each point on the topmost surface over it)."""
    rng = np.random.default_rng(seed)
    xy = _sample(ROOT, n, rng)
    base, top = program.base_z(), program.top_z()
    regions = exposed_regions(program)
    z = np.full(len(xy), np.nan)
    for layer in program.layers:
        inside = shapely.contains_xy(regions[layer.name], xy[:, 0], xy[:, 1])
        zz = np.full(inside.sum(), top[layer.name])
        if layer.roof is not None:
            zz = zz + layer.roof.rise * unit_shape(layer.contour, layer.roof.type, layer.roof.edge, xy[inside])
        z[inside] = zz
    keep = np.isfinite(z)
    xy, z = xy[keep], z[keep] + rng.normal(0, noise, keep.sum())
    z[:outliers] += rng.uniform(2, 5, outliers)  # chimneys, a tree
    assert base  # every layer has a base
    return np.column_stack([xy, z])


TRUE = Program(0.0, (Layer("L1", None, 6.0, ROOT, Roof("gable", 3.0, 0)),
                     Layer("L2", "L1", 3.5, WING, None)))


def test_wrong_heights_come_back_to_the_points():
    pts = _surface_points(TRUE, outliers=40)
    decoded = Program(0.0, (Layer("L1", None, 2.5, ROOT, Roof("gable", 1.0, 0)),  # the eaves 3.5 m low
                            Layer("L2", "L1", 1.0, WING, None)))
    got = refit_heights(decoded, pts)
    assert got.changed and got.program.layers[0].contour == ROOT and got.program.layers[1].contour == WING
    root, wing = got.program.layers
    assert root.h == pytest.approx(6.0, abs=0.05) and root.roof.type == "gable"
    assert root.roof.rise == pytest.approx(3.0, abs=0.1) and root.roof.edge == 0
    assert root.h + wing.h == pytest.approx(9.5, abs=0.05)  # the wing's top: its own points', over the new eave
    assert got.max_moved_m == pytest.approx(6.0, abs=0.05)  # the wing's top: from 2.5 + 1.0 to 9.5
    assert "2 of 2 layers moved" in got.summary()


def test_right_heights_stay_and_a_refit_program_refits_to_itself():
    pts = _surface_points(TRUE, noise=0.0)
    got = refit_heights(TRUE, pts)
    assert got.max_moved_m < 1e-6 and not got.changed
    assert got.program is TRUE


def test_a_pitched_layer_whose_points_are_flat_becomes_flat():
    flat = Program(0.0, (Layer("L1", None, 7.0, ROOT, None),))
    pts = _surface_points(flat)
    got = refit_heights(Program(0.0, (Layer("L1", None, 5.0, ROOT, Roof("hip", 2.0, 0)),)), pts)
    (layer,) = got.program.layers
    assert layer.roof is None and layer.h == pytest.approx(7.0, abs=0.03)
    assert got.changes[0].roof_before == "hip" and got.changes[0].roof_after == "flat"


def test_a_layer_without_points_keeps_its_height_above_a_parent_that_rose():
    """No point over the child: it keeps its decoded absolute eave (9 m) while its parent rises to
    its points (6 m) under it; where the parent rises past it, the child keeps the least height."""
    pts = _surface_points(Program(0.0, (Layer("L1", None, 6.0, ROOT, None),)))
    pts = pts[~shapely.contains_xy(Polygon(WING), pts[:, 0], pts[:, 1])]
    decoded = Program(0.0, (Layer("L1", None, 4.0, ROOT, None), Layer("L2", "L1", 5.0, WING, None)))
    got = refit_heights(decoded, pts)
    root, wing = got.program.layers
    assert root.h == pytest.approx(6.0, abs=0.03) and root.h + wing.h == pytest.approx(9.0)
    assert [c.name for c in got.changes] == ["L1"]
    low = Program(0.0, (Layer("L1", None, 4.0, ROOT, None), Layer("L2", "L1", 0.5, WING, None)))  # eave at 4.5 m
    root, wing = refit_heights(low, pts).program.layers
    assert wing.h == pytest.approx(MIN_LAYER_H_M)


def test_few_points_move_a_pitched_eave_but_keep_its_rise():
    pts = _surface_points(Program(0.0, (Layer("L1", None, 6.0, ROOT, Roof("gable", 3.0, 0)),)), n=6, noise=0.0)
    assert 3 <= len(pts) < 8
    got = refit_heights(Program(0.0, (Layer("L1", None, 4.0, ROOT, Roof("gable", 3.0, 0)),)), pts)
    (layer,) = got.program.layers
    assert layer.roof.rise == 3.0 and layer.h == pytest.approx(6.0, abs=1e-6)


def test_two_roots_on_one_contour_both_take_the_points_height():
    """The failure measured on Delft: the same contour decoded twice as roots, both far below."""
    pts = _surface_points(Program(0.0, (Layer("L1", None, 8.0, ROOT, None),)))
    decoded = Program(0.0, (Layer("L1", None, 2.0, ROOT, None), Layer("L2", None, 3.0, ROOT, None)))
    got = refit_heights(decoded, pts)
    assert [l.h for l in got.program.layers] == pytest.approx([8.0, 8.0], abs=0.03)
    assert got.program.layers[0].h == got.program.layers[1].h  # levelled: no sliver wall between them


def test_too_few_points_change_nothing():
    decoded = Program(0.0, (Layer("L1", None, 2.0, ROOT, None),))
    assert refit_heights(decoded, np.array([[1.0, 1.0, 9.0], [2.0, 2.0, 9.0]])).program is decoded


# --- in the model pass ------------------------------------------------------------------------------


def _pass(monkeypatch, decoded: Program, pts: np.ndarray, **opts):
    """One building through ``run_batch`` with the predictor answering ``decoded`` (in the tile frame)."""
    from arcpro_geo.processing import predictor as predictor_mod
    from arcpro_geo.processing.modelpass import PassOptions, run_batch
    from arcpro_geo.processing.predictor import Predicted, resolve_spec

    from test_run_few_points import _tile

    monkeypatch.setattr(predictor_mod._Wrapped, "predict_with_repairs",
                        lambda self, points, ground_z=None, footprints=None: [Predicted(decoded) for _ in points])
    spec = resolve_spec(None, "cpu", "greedy", 4, 0, 1, False)
    base = dict(roof_fit=False, fit_vs_lod1=False, fallback_rmse_m=1000.0, footprint_prior=False)
    (got,) = run_batch([_tile(pts)], spec, PassOptions(**{**base, **opts}))
    return got


def _top(result) -> float:
    layer = result.program["layers"][0]
    return float(layer["h"])


def test_the_pass_keeps_the_refitted_program_where_it_fits_better(monkeypatch):
    pts = _surface_points(Program(0.0, (Layer("L1", None, 7.0, ROOT, None),)))
    decoded = Program(0.0, (Layer("L1", None, 3.0, ROOT, None),))
    refit = _pass(monkeypatch, decoded, pts)
    plain = _pass(monkeypatch, decoded, pts, height_refit=False)
    assert refit.source == plain.source == "model" and refit.status == plain.status == "ok"
    assert _top(refit) == pytest.approx(7.0, abs=0.03) and _top(plain) == pytest.approx(3.0)
    assert refit.fit_rmse < 0.1 < 2.0 < plain.fit_rmse
    assert refit.message.startswith("heights refitted to the points: 1 of 1 layers moved, the most by 4.0")
    assert "height_refit" in refit.timings_s and "height_refit" not in plain.timings_s
    assert plain.message is None


def test_the_pass_keeps_the_decoded_program_where_the_refit_fits_worse(monkeypatch):
    """A refit that does not fit better is not taken (here one made deliberately wrong)."""
    import dataclasses

    from arcpro_geo.processing import modelpass
    from arcpro_geo.refine.heights import HeightRefit, LayerChange

    pts = _surface_points(Program(0.0, (Layer("L1", None, 7.0, ROOT, None),)))
    decoded = Program(0.0, (Layer("L1", None, 7.0, ROOT, None),))

    def wrong(program, points):
        moved = Program(program.ground_z, tuple(dataclasses.replace(l, h=l.h + 3.0) for l in program.layers))
        return HeightRefit(moved, (LayerChange("L1", len(points), 7.0, 10.0, 0.0, 0.0, "flat", "flat"),))

    monkeypatch.setattr(modelpass, "refit_heights", wrong)
    got = _pass(monkeypatch, decoded, pts)
    assert _top(got) == pytest.approx(7.0) and got.message is None and got.fit_rmse < 0.1


# --- the footprint fill ------------------------------------------------------------------------------

HALF = ((0.0, 0.0), (6.0, 0.0), (6.0, 8.0), (0.0, 8.0))


def _flat_points(h=6.0, n=600, seed=3, contour=ROOT):
    rng = np.random.default_rng(seed)
    xy = _sample(contour, n, rng)
    return np.column_stack([xy, np.full(len(xy), h) + rng.normal(0, 0.02, len(xy))])


def test_the_uncovered_part_of_the_footprint_becomes_a_root_at_its_points_height():
    from arcpro_geo.processing.prior import fill_footprint

    pts = _flat_points()
    decoded = Program(0.0, (Layer("L1", None, 6.0, HALF, None), Layer("L2", "L1", 2.0, ((1.0, 1.0), (3.0, 1.0), (3.0, 3.0), (1.0, 3.0)))))
    filled = fill_footprint(decoded, Polygon(ROOT), pts)
    assert [l.name for l in filled.layers] == ["L1", "L3", "L2"]  # the new root among the roots, children after
    new = filled.layer("L3")
    assert new.parent is None and Polygon(new.contour).equals(Polygon(((6, 0), (12, 0), (12, 8), (6, 8))))
    assert new.h == pytest.approx(6.0, abs=0.05) and Polygon(new.contour).exterior.is_ccw
    assert fill_footprint(TRUE, Polygon(ROOT), pts) is None  # covered already


def test_the_fill_leaves_out_pieces_without_points_or_too_small():
    from arcpro_geo.processing.prior import fill_footprint

    decoded = Program(0.0, (Layer("L1", None, 6.0, HALF, None),))
    assert fill_footprint(decoded, Polygon(ROOT), _flat_points(contour=HALF)) is None  # no point over the rest
    nearly = Program(0.0, (Layer("L1", None, 6.0, ((0.0, 0.0), (11.5, 0.0), (11.5, 8.0), (0.0, 8.0)), None),))
    assert fill_footprint(nearly, Polygon(ROOT), _flat_points()) is None  # a 0.5 m strip: under 10 %, too thin


def test_the_pass_fills_the_footprint_where_that_fits_the_points_better(monkeypatch):
    pts = _flat_points(7.0)
    decoded = Program(0.0, (Layer("L1", None, 7.0, HALF, None),))
    got = _pass(monkeypatch, decoded, pts)
    assert got.message.startswith("the footprint's uncovered part added as 1 root layer; heights refitted")
    assert len(got.program["layers"]) == 2 and got.fit_rmse < 0.1
    plain = _pass(monkeypatch, decoded, pts, height_refit=False)
    assert len(plain.program["layers"]) == 1 and plain.fit_rmse > 1.0


def test_the_fill_names_its_pieces_apart_from_every_layer():
    """Roots named L1 and L3 leave two pieces uncovered: they get names no layer has, and differ."""
    from arcpro_geo.processing.prior import fill_footprint

    left = ((0.0, 0.0), (4.0, 0.0), (4.0, 8.0), (0.0, 8.0))
    middle = ((6.0, 0.0), (7.0, 0.0), (7.0, 8.0), (6.0, 8.0))
    decoded = Program(0.0, (Layer("L1", None, 6.0, left, None), Layer("L3", None, 6.0, middle, None)))
    filled = fill_footprint(decoded, Polygon(ROOT), _flat_points())
    names = [l.name for l in filled.layers]
    assert len(names) == 4 and len(set(names)) == 4 and names[:2] == ["L1", "L3"]
