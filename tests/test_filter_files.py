"""``arcpro export`` of a run directory and ``arcpro filter`` on every filterable format: the
selection equals a direct Python computation over the programs, and the output file has the same
format with only the matching buildings."""
from __future__ import annotations

import json

import pytest
from shapely.geometry import Polygon

from arcpro_geo.export.filter_files import detect_format, file_subjects
from arcpro_geo.export.records import CityMeta
from arcpro_geo.export.run_dir import RunDirError, load_run, write_run_programs
from arcpro_geo.processing.cli import main
from test_export_fixtures import fixture_records

META = CityMeta(crs="EPSG:7415", title="fixture city", model_id="test-model")
FILES = {"cityjson": "city.city.json", "cityjsonseq": "city.city.jsonl", "usd": "city.usda",
         "citygml": "city.gml", "gpkg": "index.gpkg", "parquet": "index.parquet"}
QUERIES = [
    ("layers == 2 and layer(2).h > layer(1).h",
     lambda r: r.program is not None and len(r.program.layers) == 2 and r.program.bfs()[1].h > r.program.bfs()[0].h),
    ("any(l in layers: l.children >= 2) or verdict == 'skipped'",
     lambda r: r.verdict == "skipped" or (r.program is not None and any(len(v) >= 2 for k, v in r.program.children_map().items() if k))),
    ("max_height > 12 and fit_rmse < 0.35",
     lambda r: r.program is not None and r.program.max_height > 12 and r.fit_rmse < 0.35),
]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("run")
    records = fixture_records()
    write_run_programs(records, META, tmp / "programs.jsonl")
    (tmp / "report.json").write_text(json.dumps({"counts": {"ok": 7, "skipped": 1, "failed": 1}, "crs": "EPSG:7415"}))
    rc = main(["export", str(tmp), "--formats", "all", "--out", str(tmp / "out")])
    assert rc == 1  # one failed building: finished with per-building failures
    return records, tmp / "out"


def test_run_dir_round_trip(tmp_path):
    records = fixture_records()
    write_run_programs(records, META, tmp_path / "programs.jsonl")
    back, meta = load_run(tmp_path)
    assert meta.crs == "EPSG:7415"
    assert [r.id for r in back] == [r.id for r in records]
    for a, b in zip(records, back):
        assert (a.program, a.verdict, a.reason, a.fit_rmse, a.tile) == (b.program, b.verdict, b.reason, b.fit_rmse, b.tile)
        assert a.footprint.equals(b.footprint)
        assert (a.model is None) == (b.model is None)


def test_run_dir_errors_say_where(tmp_path):
    with pytest.raises(RunDirError, match="no programs.jsonl"):
        load_run(tmp_path)
    (tmp_path / "programs.jsonl").write_text('{"id": "a", "verdict": "ok", "program": null}\n{"id": "b", "verdict": "great"}\n')
    with pytest.raises(RunDirError, match=r"programs.jsonl:2: verdict must be one of"):
        load_run(tmp_path)
    (tmp_path / "programs.jsonl").write_text('{"id": "a", "program": {"ground_z": 0, "layers": [{"name": "L1", "h": -1}]}}\n')
    with pytest.raises(RunDirError, match=r"programs.jsonl:1: building a: program"):
        load_run(tmp_path)


@pytest.mark.parametrize("fmt", list(FILES))
@pytest.mark.parametrize("query,direct", QUERIES, ids=["paper", "children", "height_fit"])
def test_filter_selects_exactly_the_matching_buildings(exported, tmp_path, capsys, fmt, query, direct):
    records, out = exported
    src = out / FILES[fmt]
    want = [r.id for r in records if direct(r)]
    assert 0 < len(want) < len(records)
    capsys.readouterr()
    assert main(["filter", str(src), "--where", query, "--ids"]) == 0
    assert capsys.readouterr().out.split("\n")[:-1] == want
    dst = tmp_path / ("sub_" + FILES[fmt])
    assert main(["filter", str(src), "--where", query, "-o", str(dst)]) == 0
    assert detect_format(dst) == fmt
    got = file_subjects(dst)
    assert [bid for bid, _ in got] == want
    by_id = {r.id: r for r in records}
    assert all(s.program == by_id[bid].program for bid, s in got)


def test_filter_output_is_still_valid(exported, tmp_path):
    from arcpro_geo.export.usd import validate_stage
    from test_export_cityjson import check_document

    _, out = exported
    assert main(["filter", str(out / "city.city.json"), "--where", "layers >= 2", "-o", str(tmp_path / "a.city.json")]) == 0
    check_document(json.loads((tmp_path / "a.city.json").read_text()))
    assert main(["filter", str(out / "city.usda"), "--where", "layers >= 2", "-o", str(tmp_path / "a.usda")]) == 0
    assert validate_stage(tmp_path / "a.usda") == []


def test_bad_expression_is_a_usage_error_with_the_column(exported, capsys):
    _, out = exported
    assert main(["filter", str(out / "city.city.json"), "--where", "layers > 2 and heigth > 1", "--ids"]) == 2
    err = capsys.readouterr().err
    assert "column 16" in err and "known attributes" in err


def test_wrong_output_format_and_unknown_format_are_usage_errors(exported, tmp_path):
    _, out = exported
    assert main(["filter", str(out / "city.city.json"), "--where", "true", "-o", str(tmp_path / "x.usda")]) == 2
    assert main(["export", str(out), "--formats", "cityjson,fbx"]) == 2


def test_export_writes_all_formats(exported):
    _, out = exported
    for name in FILES.values():
        assert (out / name).stat().st_size > 0
    assert (out / "city.glb").exists() and (out / "city.obj").exists()


def test_footprint_wkt_keeps_full_precision(tmp_path):
    r = fixture_records()[0]
    poly = Polygon([(85000.123456789, 446000.987654321), (85010.5, 446000.25), (85010.5, 446010.75)])
    import dataclasses

    write_run_programs([dataclasses.replace(r, footprint=poly)], META, tmp_path / "programs.jsonl")
    back, _ = load_run(tmp_path, compile_models=False)
    assert back[0].footprint.equals_exact(poly, 0)
