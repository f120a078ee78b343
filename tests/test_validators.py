"""Our city files checked by the real validators: val3dity 2.6.0 (every building a valid ISO 19107
solid) and the official CityJSON 2.0 / CityGML 3.0 schemas, on the fixture programs, on the demo
city (``arcpro demo``) and on a real run (Delft, AHN3 + BGT). The negative controls prove that the
validators really run and reject what they should."""
from __future__ import annotations

import json

import pytest

from arcpro_geo.export import write_outputs
from arcpro_geo.export.records import CityMeta
from test_export_fixtures import fixture_records
from validators import invalid_features, run_val3dity

META = CityMeta(crs="EPSG:7415", title="fixture city", model_id="test-model")
pytestmark = pytest.mark.timeout(3600)


@pytest.fixture(scope="module")
def fixture_files(tmp_path_factory):
    out = tmp_path_factory.mktemp("fixture_city")
    return write_outputs(fixture_records(), META, out, "cityjson,cityjsonseq,citygml")


def _assert_all_valid(report: dict, n_features: int) -> None:
    bad = invalid_features(report)
    assert not bad, json.dumps(bad, indent=1)
    assert len(report["features"]) == n_features


def test_val3dity_fixture_city(fixture_files, val3dity, tmp_path):
    for fmt in ("cityjson", "cityjsonseq"):
        rep = run_val3dity(val3dity, fixture_files[fmt], tmp_path)
        _assert_all_valid(rep, 9)
        assert rep["validity"] is True


def test_schemas_fixture_city(fixture_files, schema_check):
    ok, out = schema_check("cityjson", fixture_files["cityjson"], fixture_files["cityjsonseq"])
    assert ok, out
    ok, out = schema_check("citygml", fixture_files["citygml"])
    assert ok, out


def test_validators_reject_broken_files(fixture_files, val3dity, schema_check, tmp_path):
    """A flipped ring is an invalid solid for val3dity; a Building holding a MultiSolid is refused
    by the CityJSON 2.0 schema."""
    doc = json.loads(fixture_files["cityjson"].read_text())
    box = next(o for k, o in doc["CityObjects"].items() if k.endswith("box"))
    box["geometry"][0]["boundaries"][0][0][0].reverse()
    flipped = tmp_path / "flipped.city.json"
    flipped.write_text(json.dumps(doc))
    bad = invalid_features(run_val3dity(val3dity, flipped, tmp_path))
    assert list(bad) == [next(k for k in doc["CityObjects"] if k.endswith("box"))], bad
    g = box["geometry"][0]
    box["geometry"] = [dict(g, type="MultiSolid", boundaries=[g["boundaries"]],
                            semantics=dict(g["semantics"], values=[g["semantics"]["values"]]))]
    multi = tmp_path / "multi.city.json"
    multi.write_text(json.dumps(doc))
    ok, out = schema_check("cityjson", multi)
    assert not ok and "oneOf" in out, out


def _modelled(run) -> int:
    lines = [json.loads(l) for l in (run / "programs.jsonl").read_text().splitlines() if l.strip()]
    return len(lines)


def test_val3dity_demo_city(demo_run, val3dity, tmp_path):
    for name in ("city.city.json", "city.city.jsonl"):
        _assert_all_valid(run_val3dity(val3dity, demo_run / name, tmp_path), _modelled(demo_run))


def test_schemas_demo_city(demo_run, schema_check):
    ok, out = schema_check("cityjson", demo_run / "city.city.json", demo_run / "city.city.jsonl")
    assert ok, out
    ok, out = schema_check("citygml", demo_run / "city.gml")
    assert ok, out


def test_val3dity_delft(delft_run, val3dity, tmp_path):
    for name in ("city.city.json", "city.city.jsonl"):
        _assert_all_valid(run_val3dity(val3dity, delft_run / name, tmp_path), 160)


def test_schemas_delft(delft_run, schema_check):
    ok, out = schema_check("cityjson", delft_run / "city.city.json", delft_run / "city.city.jsonl")
    assert ok, out
    ok, out = schema_check("citygml", delft_run / "city.gml")
    assert ok, out
