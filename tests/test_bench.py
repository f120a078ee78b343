"""Benchmark runners: dataset loaders, Table 2 rows, R_s, writers, the report page, the CLI.

A tiny randomly initialised checkpoint stands in for the shipped model: the tests check the
machinery (every loader path, columns, failure counting, files), not the model's quality.
"""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from arcpro_geo.bench.cases import HELD_OUT_SEED_BASE, BenchCase, load_cases
from arcpro_geo.bench.quality import QualitySettings, run_quality, summarise_records
from arcpro_geo.bench.report import COLUMNS, describe_checkpoint, write_quality
from needs import needs_shared

DATA_OF = {"denhaag": "lod2/DenHaag_01.city.json", "rotterdam": "lod2/rotterdam_subset.json", "ahn3": "buildings"}

FAST = QualitySettings(samples=500, lfd_limit=1, lfd_sets=2, best_of=2)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    from arcpro_geo.model.checkpoint import build_metadata, save_checkpoint
    from arcpro_geo.model.config import model_config
    from arcpro_geo.model.net import ArcProModel

    import torch

    torch.manual_seed(0)  # the same untrained weights whichever tests ran before (they draw from torch's RNG)
    path = tmp_path_factory.mktemp("model") / "tiny.safetensors"
    m = ArcProModel(model_config("tiny"))
    save_checkpoint(path, m, build_metadata(m, step=3, samples_seen=96))
    return str(path)


@pytest.fixture(scope="module")
def predictor(ckpt):
    from arcpro_geo.bench.methods import load_predictor

    return load_predictor(ckpt)


@pytest.mark.parametrize("name", [pytest.param(n, marks=needs_shared(DATA_OF[n])) for n in DATA_OF]
                         + ["synthetic", "synthetic-4gon", "synthetic-6gon"])
def test_every_dataset_loads(name):
    cases, spec = load_cases(name, limit=2)
    assert len(cases) == 2 and spec.name == name
    for c in cases:
        assert c.points_m.ndim == 2 and c.points_m.shape[1] == 3 and len(c.points_m) >= 40
        assert np.isfinite(c.points_m).all() and c.scale > 0
        assert (c.reference is None) == (name == "ahn3")
    if name in ("denhaag", "rotterdam"):
        assert {c.group for c in cases} <= {"flat", "pitched"}
        assert all(c.ground_z is not None for c in cases)
    if name.startswith("synthetic"):
        assert all(int(c.id.split("_")[1]) >= HELD_OUT_SEED_BASE > 2 ** 31 for c in cases)  # never trained on
    if name.endswith("gon"):
        n = int(name[-4])
        assert all(len(c.truth.layers) == 1 and len(c.truth.layers[0].contour) == n for c in cases)


def test_synthetic_is_reproducible_and_sweepable():
    a, _ = load_cases("synthetic", limit=2)
    b, _ = load_cases("synthetic", limit=2, synth_overrides={"n_points": (300, 300)})
    assert [c.id for c in a] == [c.id for c in b]
    assert all(len(c.points_m) == 300 for c in b)
    assert np.array_equal(a[0].points_m, load_cases("synthetic", limit=1)[0][0].points_m)


def test_quality_rows_have_table2_columns(predictor, ckpt):
    r = run_quality("synthetic", ["arcpro", "arcpro-bestk", "obb", "hull-extrusion"], predictor, describe_checkpoint(ckpt),
                    limit=2, settings=FAST)
    rows = {row["method"]: row for row in r.rows}
    assert set(rows) == {"arcpro", "arcpro-bestk", "obb", "hull-extrusion"}
    for row in rows.values():
        for key, _, _ in COLUMNS:
            assert key in row
        for key in ("layer_accuracy", "vertex_error", "root_vertices"):
            assert key in row
        assert row["n"] == 2 and row["n_lfd"] <= 1
    assert rows["obb"]["n_vertices"] == 8 and rows["obb"]["n_faces"] == 12 and rows["obb"]["root_vertices"] == 4
    assert rows["obb"]["hd_sq_unit"] == pytest.approx(np.mean([x["hd_unit"] ** 2 for x in r.records
                                                                if x["method"] == "obb"]))
    assert r.model["step"] == 3 and r.model["samples_seen"] == 96 and len(r.model["sha256"]) == 64


def test_the_height_refit_method_moves_heights_and_keeps_the_structure(predictor):
    """``arcpro-heights`` is greedy decoding with the height refit: the same structure as
    ``arcpro``'s programs, kept only where it fits the points better (the shipped default of
    ``arcpro predict``)."""
    from arcpro_geo.bench.methods import predict_options, run_method
    from arcpro_geo.model.decode import Strategy

    assert predict_options("arcpro-heights") == {"strategy": Strategy(), "heights": True}
    cases, _ = load_cases("synthetic", limit=3)
    plain = run_method("arcpro", cases, predictor)
    refit = run_method("arcpro-heights", cases, predictor)
    assert any(a.program != b.program for a, b in zip(plain, refit))
    for a, b in zip(plain, refit):
        assert [(l.name, l.parent, l.contour) for l in a.program.layers] == \
            [(l.name, l.parent, l.contour) for l in b.program.layers]


def test_the_roof_fit_method_keeps_whichever_fits_the_points_better(predictor):
    """``arcpro-roof-fit`` is ``arcpro-heights`` with the fitted roofs on the cloud's outline as a
    second candidate: each building gets the model's refitted program or fitted roofs, whichever
    surface its points lie closer to (an untrained model's programs lose to the fitted roofs)."""
    from arcpro_geo.bench.methods import run_method
    from arcpro_geo.metrics.fit import point_fit

    cases, _ = load_cases("synthetic", limit=2)
    heights = run_method("arcpro-heights", cases, predictor)
    fitted = run_method("arcpro-roof-fit", cases, predictor)
    assert any(a.program != b.program for a, b in zip(heights, fitted))
    for c, a, b in zip(cases, heights, fitted):
        assert b.mesh is not None and b.error is None
        if b.program != a.program:
            assert point_fit(c.points_m, b.mesh).rmse_m < point_fit(c.points_m, a.mesh).rmse_m


def test_success_rate_counts_failures(predictor):
    """A 5-point cloud is below the predictor's minimum: the model fails on it, the other case
    counts, and the means are over the successful building only."""
    good, _ = load_cases("synthetic", limit=1)
    bad = BenchCase("tiny_cloud", good[0].points_m[:5], "all", good[0].reference, None, good[0].truth)
    r = run_quality("synthetic", ["arcpro"], predictor, None, settings=FAST, cases=[good[0], bad], spec=_spec())
    row = r.rows[0]
    assert row["n"] == 2 and row["n_ok"] == 1 and row["success_rate"] == 0.5
    failed = [x for x in r.records if not x["ok"]]
    assert [x["id"] for x in failed] == ["tiny_cloud"] and failed[0]["hd_unit"] is None and failed[0]["error"]
    assert row["hd_unit"] == pytest.approx([x for x in r.records if x["ok"]][0]["hd_unit"])
    assert row["layer_accuracy"] <= 0.5  # the failure counts as a wrong layer count


def _spec():
    from arcpro_geo.bench.cases import DatasetSpec

    return DatasetSpec("synthetic", 2, 0, {})


def test_groups_and_all_rows():
    recs = [{"id": str(i), "group": g, "method": "obb", "ok": ok, "seconds": 0.1, "hd_unit": h, "lfd": None,
             **{k: 1.0 for k in ("n_vertices", "n_faces", "n_planes", "hd_m", "hd_sq_unit", "chamfer_l1_unit",
                                 "fit_rmse_m", "fit_p90_m")}}
            for i, (g, ok, h) in enumerate([("flat", True, 0.1), ("flat", False, None), ("pitched", True, 0.3)])]
    assert summarise_records(recs, "obb", "flat")["success_rate"] == 0.5
    all_row = summarise_records(recs, "obb", "all")
    assert all_row["n"] == 3 and all_row["success_rate"] == pytest.approx(2 / 3)
    assert all_row["hd_unit"] == pytest.approx(0.2) and all_row["hd_unit_median"] == pytest.approx(0.2)


@needs_shared("buildings")
def test_writers_and_ahn3_without_reference(tmp_path, predictor):
    r = run_quality("ahn3", ["arcpro", "hull-extrusion", "footprint-lod1"], predictor, None, limit=2, settings=FAST)
    paths = write_quality(r, tmp_path)
    assert set(paths) == {"md", "csv", "json"} and all(p.is_file() for p in paths.values())
    md = paths["md"].read_text()
    assert "| method | group | n | #V | #F | #P | R_s | fit RMSE (m)" in md and "HD (unit)" not in md
    with open(paths["csv"]) as f:
        rows = list(csv.DictReader(f))
    assert [x["method"] for x in rows] == ["arcpro", "hull-extrusion"] and "fit_rmse_m" in rows[0]
    assert r.skipped == {"footprint-lod1": "no footprints in this dataset"}
    d = json.loads(paths["json"].read_text())
    assert d["dataset"]["name"] == "ahn3" and len(d["records"]) == 4 and d["rows"][0]["hd_unit"] is None


@needs_shared("lod2/DenHaag_01.city.json")
def test_denhaag_flat_pitched_rows_and_report_page(tmp_path, predictor, ckpt):
    from arcpro_geo.bench.page import ReportPlan, make_report

    plan = ReportPlan(denhaag=4, picture_buildings=1, lfd_limit=1)
    page = make_report(tmp_path, ckpt, plan, log=lambda m: None, parts=("quality", "pictures"),
                       quality_runs=(("denhaag", ("arcpro", "obb")),))
    text = page.read_text()
    assert "| ArcPro (paper) | 64 | 36 | 14 | 100% | 0.0154 | 3873 | 27 | 32 | 15 | 100% | 0.0219 | 4932 |" in text
    assert "HD²" in text and "sha256 " in text and "step 3" in text
    q = json.loads((tmp_path / "bench" / "quality_denhaag.json").read_text())
    groups = {(r["method"], r["group"]) for r in q["rows"]}
    assert ("arcpro", "all") in groups and ("obb", "all") in groups and len(groups) >= 4
    assert (tmp_path / "images" / "bench_grid_denhaag.png").stat().st_size > 10_000
    assert "images/bench_grid_denhaag.png" in text


def test_sweep_plot(tmp_path):
    from arcpro_geo.bench.sweeps import run_sweep, sweep_markdown, write_sweep

    r = run_sweep("points", ["obb"], None, n_buildings=2, values=[200, 600], settings=FAST, seeds=(0, 1))
    assert [p["value"] for p in r.points] == [200, 600] and all(p["n"] == 4 and p["n_seeds"] == 2 for p in r.points)
    for p in r.points:  # mean and spread over the seeds' means
        assert p["hd_unit"] == pytest.approx(np.mean(p["hd_unit_per_seed"]))
        assert p["hd_unit_sd"] == pytest.approx(np.std(p["hd_unit_per_seed"], ddof=1)) and p["hd_unit_sd"] > 0
    paths = write_sweep(r, tmp_path)
    assert paths["png"].stat().st_size > 5_000 and "| 600 |" in sweep_markdown(r) and " ± " in sweep_markdown(r)


def test_sweep_normalises_by_the_reference_not_the_corrupted_input():
    """Dropping points shrinks the input's extent, not the reference's: the scale of a case under
    incompleteness equals that of the same building complete."""
    full, _ = load_cases("synthetic", limit=2, synth_overrides={"incomplete_ratio": (0.0, 0.0)})
    half, _ = load_cases("synthetic", limit=2, synth_overrides={"incomplete_ratio": (0.7, 0.7)})
    assert [c.reference_scale for c in full] == [c.reference_scale for c in half]
    assert any(h.scale < f.scale for f, h in zip(full, half))
    from arcpro_geo.bench.sweeps import run_sweep

    r = run_sweep("incompleteness", ["obb"], None, n_buildings=1, values=[0.7], settings=FAST, seeds=(0,))
    assert r.settings["scale_by"] == "reference"


def test_decode_speed_rows(predictor):
    from arcpro_geo.bench.speed import decode_rows, speed_markdown, SpeedResult, _ratio

    cases, _ = load_cases("synthetic", limit=2)
    rows = decode_rows(predictor, [c.points_m for c in cases], repeats=1)
    assert all(r.value > 0 and r.unit == "buildings/s" for r in rows)
    by = {r.name: r for r in rows}
    ratio = _ratio(by, "predict batched, KV cache", "predict batched, no KV cache", "KV cache / no cache")
    md = speed_markdown(SpeedResult(tuple(rows), (ratio,), None, {}, {}))
    assert "KV cache / no cache" in md


@needs_shared("lod2/rotterdam_subset.json")
def test_cli_quality_and_errors(tmp_path, ckpt):
    from arcpro_geo.processing.cli import main

    assert main(["bench", "quality", "--dataset", "rotterdam", "--limit", "2", "--methods", "arcpro,obb",
                 "--model", ckpt, "--out", str(tmp_path), "--lfd-limit", "0", "--samples", "500"]) == 0
    assert (tmp_path / "quality_rotterdam.csv").is_file()
    assert main(["bench", "quality", "--dataset", "nowhere"]) == 2
    assert main(["bench", "quality", "--dataset", "synthetic", "--methods", "arcpro,magic"]) == 2
    assert main(["bench", "quality", "--dataset", "synthetic", "--limit", "1", "--methods", "arcpro",
                 "--model", str(tmp_path / "missing.safetensors")]) == 3


@needs_shared("lod2/rotterdam_subset.json")
def test_reference_cases_score_party_walls_apart():
    """Rotterdam's references lack the walls its terraces' houses share: every case knows the
    footprints around it, and the footprint LOD1's HD with the party walls left out is below its
    plain HD, which a point halfway up such a wall sets; synthetic cases have no such column."""
    import shapely

    cases, spec = load_cases("rotterdam", limit=3, seed=0)
    assert all(c.neighbours is not None for c in cases)
    assert all(c.neighbours.is_empty or shapely.distance(c.neighbours, c.footprint) < 0.3 for c in cases)
    assert sum(not c.neighbours.is_empty for c in cases) >= 2
    result = run_quality("rotterdam", ["footprint-lod1"], cases=cases, spec=spec,
                         settings=QualitySettings(samples=2000, lfd_limit=0))
    recs = [r for r in result.records if r["ok"]]
    assert recs and all(r["hd_open_unit"] <= r["hd_unit"] + 1e-12 for r in recs)
    assert any(r["hd_open_unit"] < 0.8 * r["hd_unit"] for r in recs)
    synth, spec = load_cases("synthetic", limit=2, seed=HELD_OUT_SEED_BASE)
    res = run_quality("synthetic", ["obb"], cases=synth, spec=spec, settings=QualitySettings(samples=500, lfd_limit=0))
    assert all(r["hd_open_unit"] is None for r in res.records)
    assert all(row["hd_open_unit"] is None for row in res.rows)


# ---------------------------------------------------------------- the committed page and its result files

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "bench"


def test_committed_page_is_exactly_the_report_of_the_committed_results(tmp_path):
    """docs/benchmarks.md is `arcpro bench report --page-only` of docs/bench/*.json, byte for byte."""
    from arcpro_geo.bench.page import write_page

    page = write_page(tmp_path, results=RESULTS)
    assert page.read_text() == (ROOT / "docs" / "benchmarks.md").read_text()


def _command(d: dict) -> str | None:
    return d.get("command") or (d.get("settings") or {}).get("command")


@pytest.mark.parametrize("path", sorted(RESULTS.glob("*.json")), ids=lambda p: p.name)
def test_every_result_file_records_a_command_that_reproduces_it(path):
    import shlex

    from arcpro_geo.processing.cli import build_parser

    d = json.loads(path.read_text())
    cmd = _command(d)
    assert cmd, f"{path.name} does not record the command that produced it"
    env = d.get("environment") or (d.get("provenance") or {}).get("environment") or {}
    assert env.get("versions", {}).get("arcpro-geo"), f"{path.name} does not record the package versions"
    words = shlex.split(cmd)
    if words[0] == "python":
        assert (ROOT / words[1]).is_file(), f"{path.name}: {words[1]} is not a committed script"
        return
    assert words[:2] == ["arcpro", "bench"]
    args = build_parser().parse_args(words[1:])
    if d["kind"] == "quality":
        s = d["settings"]
        assert (args.dataset, args.seed, args.samples, args.lfd_limit, args.best_of) == (
            d["dataset"]["name"], s["seed"], s["samples"], s["lfd_limit"], s["best_of"])
        assert args.limit == d["dataset"]["limit"] and set(args.methods.split(",")) == set(d["methods"]) | set(d["skipped_methods"])
        assert len(d["model"]["sha256"]) == 64 if d["model"] else True
    elif d["kind"] == "sweep":
        assert (args.name, args.buildings) == (d["name"], d["n_buildings"])
        assert [int(x) for x in args.seeds.split(",")] == d["seeds"] and args.methods.split(",") == d["methods"]
