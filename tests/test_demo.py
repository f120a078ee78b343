"""``arcpro demo`` on a small city: inputs, a finished run with every format, and the accuracy."""
from __future__ import annotations

import json

import pytest

from arcpro_geo.processing.cli import main

pytestmark = pytest.mark.timeout(300)


def test_demo_small_city(tmp_path, capsys):
    from arcpro_geo.processing.predictor import make_tiny_checkpoint

    model = make_tiny_checkpoint(tmp_path / "tiny.safetensors")
    out = tmp_path / "demo"
    code = main(["demo", "--out", str(out), "--buildings", "8", "--model", model, "--quiet",
                 "--formats", "cityjson,gpkg,obj"])
    assert code in (0, 1)
    text = capsys.readouterr().out
    assert "demo accuracy" in text and str(out / "run") in text
    lines = [json.loads(l) for l in (out / "run" / "programs.jsonl").read_text().splitlines()]
    truth = [json.loads(l) for l in (out / "city" / "truth.jsonl").read_text().splitlines()]
    assert [l["id"] for l in lines] == [t["id"] for t in truth]
    acc = json.loads((out / "run" / "demo_accuracy.json").read_text())
    assert acc["n_with_truth"] == len(truth) and acc["n_scored"] >= 1
    assert acc["mean_hausdorff_m"] > 0 and 0 <= acc["layer_count_accuracy"] <= 1
    no_points = json.loads((out / "city" / "city.json").read_text())["hard_cases"].get("no_points", [])
    for bid in no_points:
        assert next(l for l in lines if l["id"] == bid)["verdict"] == "skipped"
    assert (out / "run" / "city.obj").is_file()


def test_demo_without_a_model_fails_up_front(tmp_path, monkeypatch, capsys):
    import arcpro_geo.processing.predictor as pred

    monkeypatch.setattr(pred, "DEFAULT_CHECKPOINT", tmp_path / "missing.safetensors")
    assert main(["demo", "--out", str(tmp_path / "d"), "--quiet"]) == 2
    assert "default checkpoint is missing" in capsys.readouterr().err
    assert not (tmp_path / "d" / "city").exists()
