"""Buildings with at least ``min_points`` but fewer points than the model accepts: the model is
not asked (so no batch fails and is retried building by building), the footprint LOD1 extrusion
is kept with reason ``few_points``, and the run succeeds."""
from __future__ import annotations

import json

import pytest

from arcpro_geo.model.predictor import MIN_POINTS
from arcpro_geo.processing import predictor as predictor_mod
from arcpro_geo.processing.cli import main

from test_run_common import base_args, make_inputs, read_lines, report


@pytest.fixture(scope="module")
def sparse(tmp_path_factory):
    return make_inputs(tmp_path_factory.mktemp("few_points"), n_points=400, extra=False)


def test_few_points_get_the_lod1_without_asking_the_model(sparse, tmp_path, monkeypatch):
    asked: list[int] = []
    real = predictor_mod._Wrapped.predict_with_repairs

    def spy(self, points, ground_z=None, footprints=None):
        asked.extend(len(p) for p in points)
        return real(self, points, ground_z, footprints)

    monkeypatch.setattr(predictor_mod._Wrapped, "predict_with_repairs", spy)
    out = tmp_path / "run"
    assert main(base_args(sparse, out)) == 0
    lines = {l["id"]: l for l in read_lines(out)}
    few = [l for l in lines.values() if l["reason"] == "few_points"]
    modelled = [l for l in lines.values() if l["verdict"] in ("ok", "degraded") and l["reason"] != "few_points"]
    assert few and modelled, "the fixture must have both kinds of building"
    for l in few:
        assert 3 <= l["n_points"] < MIN_POINTS
        assert l["verdict"] == "degraded" and l["fallback"] == "lod1" and l["source"] == "lod1"
        assert l["program"] is not None and l["fit_rmse"] is not None
        assert len(l["program"]["layers"]) == 1 and l["program"]["layers"][0].get("roof") is None
    assert asked and min(asked) >= MIN_POINTS  # the model saw only buildings it accepts
    assert sorted(asked) == sorted(l["n_points"] for l in lines.values() if l["n_points"] and l["n_points"] >= MIN_POINTS)
    rep = report(out)
    assert rep["counts"]["failed"] == 0 and rep["reasons"]["degraded"]["few_points"] == len(few)
    city = json.loads((out / "city.city.json").read_text())
    assert all(l["id"] in city["CityObjects"] for l in few)  # exported like any other building
