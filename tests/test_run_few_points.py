"""Buildings with at least ``min_points`` but fewer points than the model accepts: the model is
not asked (so no batch fails and is retried building by building); the fitted roof is kept where
it fits the points better than the footprint LOD1 extrusion (ok), the extrusion otherwise
(degraded), both with reason ``few_points``, and the run succeeds."""
from __future__ import annotations

import json
import re

import pytest

from arcpro_geo.model.predictor import MIN_POINTS
from arcpro_geo.processing.cli import main

from needs import delft_tiles, needs_shared
from test_run_common import base_args, make_inputs, read_lines, report, spy_predictions


@pytest.fixture(scope="module")
def sparse(tmp_path_factory):
    return make_inputs(tmp_path_factory.mktemp("few_points"), n_points=400, extra=False)


def test_few_points_get_the_lod1_without_asking_the_model(sparse, tmp_path, monkeypatch):
    asked = spy_predictions(monkeypatch)
    out = tmp_path / "run"
    assert main(base_args(sparse, out)) == 0
    lines = {l["id"]: l for l in read_lines(out)}
    few = [l for l in lines.values() if l["reason"] == "few_points"]
    modelled = [l for l in lines.values() if l["verdict"] in ("ok", "degraded") and l["reason"] != "few_points"]
    assert few and modelled, "the fixture must have both kinds of building"
    kinds = set()
    for l in few:
        assert 3 <= l["n_points"] < MIN_POINTS
        assert l["program"] is not None and l["fit_rmse"] is not None
        assert l["message"].startswith(f"{l['n_points']} points, fewer than the {MIN_POINTS} the model accepts")
        ours, lod1 = map(float, re.search(r"fit RMSE ([\d.]+) m, the footprint LOD1 extrusion's ([\d.]+) m",
                                          l["message"]).groups())
        if l["verdict"] == "ok":  # the fitted roof, kept because it fits better than the extrusion
            assert l["source"] == "roof_fit" and l["fallback"] is None and ours <= lod1
            assert round(l["fit_rmse"], 2) == ours
        else:
            assert l["verdict"] == "degraded" and l["fallback"] == "lod1" and l["source"] == "lod1"
            assert ours > lod1 and round(l["fit_rmse"], 2) == lod1
            assert len(l["program"]["layers"]) == 1 and l["program"]["layers"][0].get("roof") is None
        kinds.add(l["verdict"])
    assert kinds == {"ok", "degraded"}, "the fixture must have both outcomes"
    assert asked and min(asked) >= MIN_POINTS  # the model saw only buildings it accepts
    assert sorted(asked) == sorted(l["n_points"] for l in lines.values() if l["n_points"] and l["n_points"] >= MIN_POINTS
                                   and "the model was not asked" not in (l["message"] or ""))  # model_skip_rmse_m
    rep = report(out)
    assert rep["counts"]["failed"] == 0
    assert rep["reasons"]["degraded"]["few_points"] == sum(l["verdict"] == "degraded" for l in few)
    city = json.loads((out / "city.city.json").read_text())
    assert all(l["id"] in city["CityObjects"] for l in few)  # exported like any other building


def _tile(xyz, bid="b"):
    """The parts of a tiling BuildingTile the model pass reads: a 12 m x 8 m footprint at a CRS
    origin, its points in the tile frame."""
    from types import SimpleNamespace

    import numpy as np
    from shapely.geometry import box

    origin = np.array([85000.0, 447000.0, 1.0])
    xyz = np.asarray(xyz, dtype=np.float32)
    return SimpleNamespace(id=bid, footprint=SimpleNamespace(polygon=box(85000.0, 447000.0, 85012.0, 447008.0)),
                           origin=origin, xyz_local=xyz,
                           n_points=len(xyz), stats=SimpleNamespace(note=None), tile=(0, 0))


def test_one_point_gives_the_lod1_and_a_few_points_a_fitted_roof():
    """With the footprint known, one point gives a height (the LOD1 extrusion, degraded) and a
    dozen points on a gable roof a fitted gable that beats the extrusion (ok); neither asks the
    model (a floor of 20 points)."""
    import numpy as np

    from arcpro_geo.dsl.roofgeom import unit_shape
    from arcpro_geo.processing.modelpass import PassOptions, _few_points

    opts = PassOptions(roof_fit_parts=4)
    one = _few_points(_tile([[6.0, 4.0, 6.2]]), 20, opts)
    assert one.status == "degraded" and one.reason == "few_points" and one.source == "lod1"
    assert one.program["layers"][0]["h"] == pytest.approx(6.2, abs=1e-3) and "roof" not in one.program["layers"][0]

    rng = np.random.default_rng(3)
    xy = rng.uniform([0.5, 0.5], [11.5, 7.5], (12, 2))
    ring = ((0.0, 0.0), (12.0, 0.0), (12.0, 8.0), (0.0, 8.0))
    z = 5.0 + 3.0 * unit_shape(ring, "gable", 0, xy) + rng.normal(0, 0.03, 12)
    few = _few_points(_tile(np.column_stack([xy, z])), 20, opts)
    assert few.status == "ok" and few.reason == "few_points" and few.source == "roof_fit", few.message
    (layer,) = few.program["layers"]
    assert layer["roof"]["type"] == "gable" and layer["roof"]["rise"] == pytest.approx(3.0, abs=0.3)
    assert layer["h"] == pytest.approx(5.0, abs=0.3) and few.fit_rmse < 0.1


@needs_shared("delft")
def test_a_flat_roof_on_the_footprint_is_ok_not_a_fallback(monkeypatch):
    """A flat roof fitted on the footprint is the LOD1 extrusion's own shape: measured at the
    LOD1's height as well as at the least-squares one, it never fits worse than the extrusion, so
    a flat building is ``ok`` (the fitted roof), not ``degraded`` to the extrusion. On these real
    flat Delft buildings the least-squares height alone loses to the extrusion (by millimetres:
    points below a roof but near a wall count by their distance to the wall)."""
    from arcpro_geo.processing import modelpass
    from arcpro_geo.processing.modelpass import PassOptions, _few_points

    tiles = delft_tiles("b31e18915", "b31e1feb1", "b31c59cdc")
    opts = PassOptions(roof_fit_parts=6)
    for t in tiles:
        got = _few_points(t, 10 ** 6, opts)
        assert got.status == "ok" and got.source == "roof_fit", got.message
        assert all("roof" not in layer for layer in got.program["layers"])
    monkeypatch.setattr(modelpass, "_flats_at_percentile", lambda *a: None)
    for t in tiles:
        plain = _few_points(t, 10 ** 6, opts)
        assert plain.status == "degraded" and plain.source == "lod1", plain.message


def test_where_the_compiler_refuses_the_parts_one_split_fewer_is_kept(monkeypatch):
    """A fitted program the compiler refuses (a part's sliver edge) does not cost the building its
    fitted roof: the parts of the search's step before are compiled instead."""
    import numpy as np

    import arcpro_geo.processing.modelpass as mp
    from arcpro_geo.compiler import CompileError

    real = mp.compile_program

    def refuse_three(program, *a, **k):
        if len(program.layers) >= 3:
            raise CompileError("roof_failed", "the shed roof solid is not closed")
        return real(program, *a, **k)

    monkeypatch.setattr(mp, "compile_program", refuse_three)
    rng = np.random.default_rng(5)
    xy = rng.uniform([0.2, 0.2], [11.8, 7.8], (400, 2))
    z = np.select([xy[:, 0] < 4, xy[:, 0] < 8], [4.0, 9.0], 6.0) + rng.normal(0, 0.03, 400)  # three flat parts
    got = mp._few_points(_tile(np.column_stack([xy, z])), 10 ** 6, mp.PassOptions(roof_fit_parts=6))
    assert got.source == "roof_fit" and len(got.program["layers"]) == 2, got.message
