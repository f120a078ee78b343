"""``arcpro run`` end to end on a small synthetic scene with the tiny random model: verdicts for
every footprint, the run-directory format, bad inputs and their exit codes, options precedence."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from arcpro_geo.processing.cli import main
from arcpro_geo.processing.options import RunConfigError, RunOptions, options_markdown, resolve_options

from test_run_common import base_args, inputs, read_lines, report  # noqa: F401  (fixture)

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def finished(inputs, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "r"
    code = main(base_args(inputs, out, "--formats", "cityjson,gpkg"))
    return out, code


def test_every_footprint_gets_a_verdict_in_footprint_order(inputs, finished):
    out, code = finished
    lines = read_lines(out)
    assert [l["id"] for l in lines] == inputs["ids"]
    assert code == 0  # nothing failed (skipped and degraded are not failures)
    by_id = {l["id"]: l for l in lines}
    assert by_id["street_lot"]["verdict"] == "skipped" and by_id["street_lot"]["reason"] == "no_points"
    assert by_id["sliver"]["verdict"] == "skipped" and by_id["sliver"]["reason"] == "footprint_rejected"
    for bid in inputs["ids"][:-2]:
        line = by_id[bid]
        assert line["verdict"] in ("ok", "degraded"), line
        assert line["program"] is not None and line["fit_rmse"] is not None and line["footprint_wkt"]
        assert line["crs"] == "EPSG:28992" and line["model_id"]


def test_report_and_exports(inputs, finished):
    out, _ = finished
    rep = report(out)
    lines = read_lines(out)
    assert sum(rep["counts"].values()) == len(lines) == len(inputs["ids"])
    for verdict, n in rep["counts"].items():
        assert n == sum(l["verdict"] == verdict for l in lines)
    assert set(rep) >= {"config", "versions", "model", "seed", "timings_s", "started_at", "finished_at"}
    assert rep["model"]["hash"] and rep["versions"]["numpy"] == np.__version__
    assert rep["config"]["min_points"] == 1
    assert (out / "city.city.json").is_file() and (out / "index.gpkg").is_file()
    from arcpro_geo.export.run_dir import load_run

    records, meta = load_run(out)  # what `arcpro export` reads: the programs recompile
    assert meta.crs == "EPSG:28992"
    assert all(r.model is not None for r in records if r.verdict in ("ok", "degraded"))


def test_programs_respect_ground_prior_and_footprint(inputs, finished):
    import shapely
    from arcpro_geo.dsl import program_from_json

    out, _ = finished
    scene = inputs["scene"]
    for line in read_lines(out):
        if line["program"] is None:
            continue
        p = program_from_json(line["program"])
        b = next(b for b in scene.buildings if b.id == line["id"])
        true_ground = float(scene.ground_z((b.x0 + b.x1) / 2, 0))
        assert abs(p.ground_z - true_ground) < 0.5  # the tiling stage's ground estimate, not the model's
        fp = shapely.from_wkt(line["footprint_wkt"])
        roots = shapely.union_all([shapely.Polygon(l.contour) for l in p.layers if l.parent is None])
        if line["verdict"] == "degraded":  # the LOD1 fallback is the footprint itself
            assert roots.symmetric_difference(fp).area < 1e-6 * fp.area


def test_rerun_of_finished_run_is_identical(inputs, finished):
    out, _ = finished
    before = (out / "programs.jsonl").read_text()
    assert main(base_args(inputs, out, "--formats", "cityjson,gpkg")) == 0
    assert (out / "programs.jsonl").read_text() == before
    assert report(out)["resumed"] is True


def test_changed_configuration_is_refused(inputs, finished, capsys):
    out, _ = finished
    assert main(base_args(inputs, out, "--min-points", "5")) == 2
    assert "configuration" in capsys.readouterr().err


@pytest.mark.parametrize("case", ["missing", "corrupt", "no_crs", "wrong_crs", "empty_footprints"])
def test_bad_inputs_are_fatal_with_exit_3(inputs, tmp_path, case, capsys):
    import geopandas

    from arcpro_geo.tiling.synthetic import write_scene_laz

    points, footprints, extra = inputs["points"], inputs["footprints"], []
    if case == "missing":
        points = str(tmp_path / "nope.laz")
    elif case == "corrupt":
        points = str(tmp_path / "corrupt.laz")
        Path(points).write_bytes(Path(inputs["points"]).read_bytes()[:2000])
    elif case == "no_crs":
        points = write_scene_laz(inputs["scene"], tmp_path / "nocrs.laz", 2000, with_crs=False)
    elif case == "wrong_crs":
        extra = ["--points-crs", "EPSG:32631"]  # UTM 31N: same numbers, somewhere else
    elif case == "empty_footprints":
        footprints = str(tmp_path / "empty.gpkg")
        geopandas.GeoDataFrame({"id": []}, geometry=[], crs="EPSG:28992").to_file(footprints)
    out = tmp_path / "out"
    args = ["run", "--points", points, "--footprints", footprints, "--model", inputs["model"], "--out", str(out),
            "--quiet", *extra]
    assert main(args) == 3
    err = capsys.readouterr().err
    assert "error" in err and not (out / "programs.jsonl").exists()


def test_configuration_errors_exit_2_before_reading(inputs, tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    assert main(base_args(inputs, out, "--decoding", "magic")) == 2
    assert "decoding" in capsys.readouterr().err
    assert main(base_args(inputs, out, "--formats", "pdf")) == 2
    assert main(base_args(inputs, out, "--points-crs", "EPSG:99999999")) == 2
    assert main(base_args(inputs, out, "--scheduler", "localhost:8786")) == 2
    assert main(base_args(inputs, out, "--candidates", "3")) == 2  # best-of-K needs beam or sample
    assert "candidates" in capsys.readouterr().err
    assert main(base_args(inputs, out, "--decoding", "beam", "--beam-size", "2", "--candidates", "3")) == 2
    assert not out.exists()
    import arcpro_geo.processing.predictor as pred

    monkeypatch.setattr(pred, "DEFAULT_CHECKPOINT", tmp_path / "missing.safetensors")
    args = [a for a in base_args(inputs, out) if a not in ("--model", inputs["model"])]
    assert main(args) == 2
    assert "default checkpoint is missing" in capsys.readouterr().err


def test_config_file_and_cli_precedence(inputs, tmp_path):
    cfg = tmp_path / "job.toml"
    cfg.write_text(f'[run]\npoints = ["{inputs["points"]}"]\nfootprints = "{inputs["footprints"]}"\n'
                   'out = "rel/out"\nmin-points = 7\nworkers = 3\nformats = ["usd", "gpkg"]\nfootprint_prior = true\n')
    o = resolve_options({"workers": 2}, cfg)
    assert o.min_points == 7 and o.workers == 2 and o.formats == ("usd", "gpkg") and o.footprint_prior is True
    assert o.out == str(tmp_path / "rel/out")  # relative to the config file
    j = tmp_path / "job.json"
    j.write_text(json.dumps({"points": inputs["points"], "footprints": inputs["footprints"], "out": "x",
                             "classes": [6], "buffer_m": 1}))
    o = resolve_options({"buffer_m": 0.5}, j)
    assert o.classes == (6,) and o.buffer_m == 0.5 and o.tiling_options().classes == (6,)
    j.write_text(json.dumps({"points": "a.laz", "footprints": "f.gpkg", "out": "x", "worker": 2}))
    with pytest.raises(RunConfigError, match="unknown option 'worker'"):
        resolve_options({}, j)
    with pytest.raises(RunConfigError, match="min_points"):
        RunOptions(points=("a",), footprints="f", out="o", min_points=0)


def test_options_table_covers_every_option():
    from dataclasses import fields

    table = options_markdown()
    assert all(f"`{f.name}`" in table for f in fields(RunOptions))
    docs = (Path(__file__).resolve().parents[1] / "docs" / "run.md").read_text()
    assert table.strip() in docs, "docs/run.md's options table is stale: paste options_markdown()"


def test_best_of_k_and_refined_run_gives_every_footprint_a_verdict(inputs, tmp_path):
    out = tmp_path / "bestk"
    assert main(base_args(inputs, out, "--decoding", "beam", "--beam-size", "3", "--candidates", "3", "--refine")) in (0, 1)
    lines = [json.loads(l) for l in (out / "programs.jsonl").read_text().splitlines()]
    assert len(lines) == len(inputs["ids"])
    report = json.loads((out / "report.json").read_text())
    assert report["config"]["candidates"] == 3 and report["config"]["refine"] is True


def test_group_points_changes_the_passes_not_the_results(inputs, finished, tmp_path):
    """``--group-points 1``: every tile its own group (a pass over the files each); the same
    programs as one group, the passes in the report, and no new configuration (a run started with
    one budget resumes with another)."""
    out, _ = finished
    tiny = tmp_path / "tiny"
    assert main(base_args(inputs, tiny, "--formats", "cityjson,gpkg", "--group-points", "1")) == 0
    strip = lambda p: [{k: v for k, v in l.items() if k not in ("timings_s",)} for l in read_lines(p)]  # noqa: E731
    assert strip(tiny) == strip(out)
    assert report(tiny)["config_hash"] == report(out)["config_hash"]
    rep = report(tiny)["tiling"]
    assert rep["group_points"] == 1 and rep["groups"] > 1 and sum(rep["footprints_per_group"]) >= rep["groups"]
    whole = tmp_path / "whole"
    assert main(base_args(inputs, whole, "--formats", "cityjson", "--group-points", "0")) == 0
    assert report(whole)["tiling"]["groups"] == 1 and report(whole)["tiling"]["points_read_again"] == 0
    assert main(base_args(inputs, tiny, "--formats", "cityjson,gpkg", "--group-points", "0")) == 0  # resumes
    assert report(tiny)["resumed"] is True


def test_negative_group_points_is_a_configuration_error(inputs, tmp_path, capsys):
    assert main(base_args(inputs, tmp_path / "r", "--group-points", "-1")) == 2
    err = capsys.readouterr().err
    assert "group_points" in err or "--group-points" in err
