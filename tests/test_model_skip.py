"""The fitted roof first: where it already fits a building's points to ``model_skip_rmse_m``, the
model is not asked (the fast path), and the programs are those of the plain path that asks it
for every building."""
from __future__ import annotations

import numpy as np
import pytest

from arcpro_geo.processing.modelpass import PassOptions, run_batch
from arcpro_geo.processing.predictor import resolve_spec

from needs import needs_shared
from test_run_common import spy_predictions
from test_run_few_points import _tile


def _gable(n: int, seed: int, noise: float, bid: str):
    from arcpro_geo.dsl.roofgeom import unit_shape

    rng = np.random.default_rng(seed)
    xy = rng.uniform([0.3, 0.3], [11.7, 7.7], (n, 2))
    ring = ((0.0, 0.0), (12.0, 0.0), (12.0, 8.0), (0.0, 8.0))
    z = 5.0 + 3.0 * unit_shape(ring, "gable", 0, xy) + rng.normal(0, noise, n)
    return _tile(np.column_stack([xy, z]), bid)


def test_a_well_fitted_roof_spares_the_model_and_a_poor_one_asks_it(monkeypatch):
    asked = spy_predictions(monkeypatch)
    spec = resolve_spec(None, "cpu", "greedy", 4, 0, 1, False)
    clean, noisy = _gable(300, 1, 0.03, "clean"), _gable(300, 2, 1.5, "noisy")
    fast = run_batch([clean, noisy], spec, PassOptions(roof_fit_parts=6, model_skip_rmse_m=0.3))
    assert asked == [300]  # only the noisy one went to the model
    assert fast[0].source == "roof_fit" and "the model was not asked" in fast[0].message
    assert fast[0].timings_s["predict"] == 0.0 and "roof_fit" in fast[0].timings_s
    assert "not asked" not in (fast[1].message or "")
    asked.clear()
    plain = run_batch([clean, noisy], spec, PassOptions(roof_fit_parts=6, model_skip_rmse_m=0.0))
    assert asked == [300, 300]
    for f, p in zip(fast, plain):
        assert (f.status, f.source, f.program, f.fit_rmse) == (p.status, p.source, p.program, p.fit_rmse)


@needs_shared("delft")
def test_delft_programs_are_the_same_with_and_without_the_skip(monkeypatch):
    """On 40 real AHN3 buildings the fast path asks the model for fewer of them and keeps exactly
    the plain path's programs (measured on all 160, dense and thinned, and on the demo city: the
    model never beat a fitted roof within 0.3 m)."""
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    from needs import shared_path

    laz = [shared_path("delft/ahn3_cropped_1.laz"), shared_path("delft/ahn3_cropped_2.laz")]
    plan = TilingPlan.prepare([str(p) for p in laz], str(shared_path("delft/bgt_pand.sqlite")),
                              TilingOptions(points_crs="EPSG:28992"))
    tiles = [t for _, t in zip(range(40), plan.iter_building_tiles())]
    spec = resolve_spec(None, "cpu", "greedy", 4, 0, 1, False)
    asked = spy_predictions(monkeypatch)
    got = {}
    for skip in (0.0, 0.3):
        asked.clear()
        got[skip] = [r for i in range(0, 40, 10)
                     for r in run_batch(tiles[i:i + 10], spec, PassOptions(roof_fit_parts=6, model_skip_rmse_m=skip))]
        got[skip, "asked"] = len(asked)
    assert got[0.0, "asked"] == 40 and got[0.3, "asked"] < 30
    for f, p in zip(got[0.3], got[0.0]):
        assert (f.id, f.status, f.source, f.program) == (p.id, p.status, p.source, p.program)
        assert f.fit_rmse == pytest.approx(p.fit_rmse, abs=1e-12)


def test_a_model_program_the_compiler_refuses_leaves_the_fitted_roof(monkeypatch):
    """Where the model's program does not compile (here: refused as invalid once rounded, as a real
    one was on a demo building), the building keeps its fitted roof, not a failed LOD1 fallback;
    without the roof fit it is failed (compile_failed) with the LOD1 fallback, as before."""
    import arcpro_geo.processing.modelpass as mp
    from arcpro_geo.compiler import CompileError

    spy_predictions(monkeypatch)
    spec = resolve_spec(None, "cpu", "greedy", 4, 0, 1, False)
    noisy = _gable(300, 2, 1.5, "noisy")
    calls = []

    def refuse_model(b, local, predicted=False, _orig=mp._Building.compiled):
        calls.append(predicted)
        if predicted:
            raise CompileError("invalid_surfaces", "once rounded to millimetres, surface 1: a ring crosses itself")
        return _orig(b, local, predicted)

    monkeypatch.setattr(mp._Building, "compiled", refuse_model)
    (got,) = run_batch([noisy], spec, PassOptions(roof_fit_parts=6, model_skip_rmse_m=0.0))
    assert True in calls  # the model was asked and its program refused
    assert got.status in ("ok", "degraded") and got.source in ("roof_fit", "lod1"), got.message
    assert "the model's program does not compile (invalid_surfaces" in got.message
    (plain,) = run_batch([noisy], spec, PassOptions(roof_fit_parts=6, model_skip_rmse_m=0.0, roof_fit=False))
    assert (plain.status, plain.reason, plain.fallback) == ("failed", "compile_failed", "lod1")
