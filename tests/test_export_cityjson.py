"""CityJSON 2.0 / CityJSONSeq: our structural and geometric checks, buildings of several parts as
BuildingParts, and write -> read round trips of programs and vertex positions. The official schemas
and val3dity run in tests/test_validators.py."""
from __future__ import annotations

import json
import subprocess
import sys

import copy

import numpy as np
import pytest

from arcpro_geo.export.cityjson import build_cityjson, write_cityjson, write_cityjsonseq
from arcpro_geo.export.read_cityjson import read_cityjson, subset_cityjson
from arcpro_geo.export.records import CityMeta
from arcpro_geo.export.validate_cityjson import ValidationReport, validate_cityjson, validate_file
from test_export_fixtures import fixture_records

META = CityMeta(crs="EPSG:7415", title="fixture city", model_id="test-model")


def check_document(doc: dict) -> None:
    """Our validator (export/validate_cityjson.py) finds no error."""
    report = validate_cityjson(doc)
    assert report.valid and report.errors == (), report.errors


def test_document_structure_and_metadata():
    records = fixture_records()
    doc = build_cityjson(records, META)
    check_document(doc)
    assert doc["type"] == "CityJSON" and doc["version"] == "2.0"
    assert doc["metadata"]["referenceSystem"] == "https://www.opengis.net/def/crs/EPSG/0/7415"
    assert doc["transform"]["scale"] == [0.001, 0.001, 0.001]
    buildings = {k for k, o in doc["CityObjects"].items() if o["type"] == "Building"}
    assert buildings == {r.id for r in records}
    ext = doc["metadata"]["geographicalExtent"]
    allv = np.concatenate([r.model.vertices for r in records if r.model is not None])
    np.testing.assert_allclose(ext, [*allv.min(0), *allv.max(0)])
    types = {r.id: doc["CityObjects"][r.id]["geometry"] for r in records}
    pair = next(r for r in records if r.id.endswith("pair"))
    assert types[pair.id] == []  # two disjoint roots: a Building with two BuildingParts, one Solid each
    pair_obj = doc["CityObjects"][pair.id]
    assert pair_obj["children"] == [f"{pair.id}-part1", f"{pair.id}-part2"]
    assert pair_obj["attributes"]["layers"] == 2  # the program stays on the Building
    for k, pid in enumerate(pair_obj["children"], start=1):
        part = doc["CityObjects"][pid]
        assert part["type"] == "BuildingPart" and part["parents"] == [pair.id] and part["attributes"] == {"part": k}
        assert [g["type"] for g in part["geometry"]] == ["Solid"]
    box = next(r for r in records if r.id.endswith("box"))
    assert types[box.id][0]["type"] == "Solid" and types[box.id][0]["lod"] == "2.2"
    skipped = doc["CityObjects"]["skip me"]
    assert skipped["geometry"] == [] and skipped["attributes"]["verdict"] == "skipped"
    assert skipped["attributes"]["reason"] == "too_few_points"
    tower = doc["CityObjects"][next(r.id for r in records if r.id.endswith("tower"))]["attributes"]
    assert tower["layers"] == 2 and tower["heights"] == [10.0, 12.5] and tower["max_height"] == 22.5
    assert tower["ground_z"] == 1.5 and tower["program"].startswith("Φ = SetGround(z=1.5)")
    assert tower["fit_rmse"] > 0 and tower["model_id"] == "test-model"


def test_geometry_has_holes_where_children_stand():
    records = fixture_records()
    doc = build_cityjson(records, META)
    twin = doc["CityObjects"][next(r.id for r in records if r.id.endswith("twin"))]["geometry"][0]
    sem = twin["semantics"]
    roofs_with_holes = [face for face, v in zip(twin["boundaries"][0], sem["values"][0])
                        if sem["surfaces"][v]["type"] == "RoofSurface" and len(face) > 1]
    assert len(roofs_with_holes) == 1 and len(roofs_with_holes[0]) == 3  # podium roof, two towers


@pytest.mark.parametrize("seq", [False, True])
def test_round_trip_programs_and_vertices(tmp_path, seq):
    records = fixture_records()
    path = tmp_path / ("city.city.jsonl" if seq else "city.city.json")
    (write_cityjsonseq if seq else write_cityjson)(records, META, path)
    back = read_cityjson(path)
    assert back.is_seq is seq and back.crs == "EPSG:7415"
    got = back.by_id()
    assert list(got) == [r.id for r in records]
    assert len(got[next(r.id for r in records if r.id.endswith("pair"))].parts) == 2
    for r in records:
        b = got[r.id]
        assert b.program == r.program
        assert b.attributes["verdict"] == r.verdict
        if r.model is None:
            assert b.surfaces == () and b.geometry_type is None
            continue
        assert len(b.surfaces) == len(r.model.surfaces)
        for s_in, s_out in zip(r.model.surfaces, b.surfaces):
            assert s_out.kind == s_in.kind and s_out.layer == r.program.layers[s_in.layer].name
            np.testing.assert_allclose(s_out.exterior, r.model.vertices[list(s_in.exterior)], atol=5e-4)
            assert len(s_out.holes) == len(s_in.holes)


def test_seq_features_are_self_contained(tmp_path):
    path = write_cityjsonseq(fixture_records(), META, tmp_path / "c.city.jsonl")
    lines = path.read_text().splitlines()
    header = json.loads(lines[0])
    assert header["CityObjects"] == {} and header["vertices"] == []
    for ln in lines[1:]:
        feat = json.loads(ln)
        assert validate_cityjson(feat, is_feature_of=header).valid
        assert feat["id"] in feat["CityObjects"]
    assert validate_file(path) == ValidationReport(True, ())


def test_subset_keeps_only_used_vertices():
    records = fixture_records()
    doc = build_cityjson(records, META)
    keep = {records[1].id, records[3].id, "skip me"}  # records[3]: the building of two parts
    sub = subset_cityjson(doc, keep)
    assert set(sub["CityObjects"]) == keep | {f"{records[3].id}-part1", f"{records[3].id}-part2"}
    check_document(sub)
    assert len(sub["vertices"]) < len(doc["vertices"])


def test_duplicate_ids_are_refused():
    r = fixture_records()[0]
    with pytest.raises(ValueError, match="duplicate building id"):
        build_cityjson([r, r], META)


def _first_solid(doc):
    for obj in doc["CityObjects"].values():
        if obj["geometry"] and obj["geometry"][0]["type"] == "Solid":
            return obj["geometry"][0]
    raise AssertionError("no Solid")


@pytest.mark.parametrize("breakage,message", [
    ("flip", "flipped ring"),
    ("drop_surface", "open shell"),
    ("bad_index", "out of range"),
    ("missing_vertex", "out of range"),
    ("semantics", "semantics values do not match"),
    ("duplicate", "duplicate vertices"),
    ("crs", "not an OGC CRS URL"),
    ("inside_out", "faces point inwards"),
])
def test_validator_rejects_broken_files(breakage, message):
    doc = copy.deepcopy(build_cityjson(fixture_records(), META))
    g = _first_solid(doc)
    shell = g["boundaries"][0]
    if breakage == "flip":
        shell[0][0].reverse()
    elif breakage == "drop_surface":
        shell.pop()
        g["semantics"]["values"][0].pop()
    elif breakage == "bad_index":
        shell[0][0][0] = 10**6
    elif breakage == "missing_vertex":
        doc["vertices"].pop()
    elif breakage == "semantics":
        g["semantics"]["values"][0].pop()
    elif breakage == "duplicate":
        doc["vertices"].append(list(doc["vertices"][0]))
    elif breakage == "crs":
        doc["metadata"]["referenceSystem"] = "EPSG:7415"
    elif breakage == "inside_out":
        for face in shell:
            for ring in face:
                ring.reverse()
    report = validate_cityjson(doc)
    assert not report.valid
    assert any(message in e for e in report.errors), report.errors


_CJIO_PROBE = """
import json, sys
from cjio.cityjson import CityJSON
with open(sys.argv[1]) as f:
    cm = CityJSON(file=f)
print(json.dumps({"version": cm.get_version(), "epsg": cm.get_epsg(), "transform": cm.is_transform(),
                  "duplicates": cm.remove_duplicate_vertices(), "orphans": cm.remove_orphan_vertices(),
                  "info": cm.get_info(long=True), "bbox": cm.get_bbox(), "computed": cm.calculate_bbox()}))
"""


def test_cjio_reads_our_file(tmp_path):
    """cjio, in a separate process: importing cjio patches the json module process-wide (floats
    written with 6 decimals), which must never leak into our writers."""
    records = fixture_records()
    path = write_cityjson(records, META, tmp_path / "c.city.json")
    proc = subprocess.run([sys.executable, "-c", _CJIO_PROBE, str(path)], capture_output=True, text=True,
                          timeout=120, check=True)
    rep = json.loads(proc.stdout.strip().splitlines()[-1])
    assert rep["version"] == "2.0" and rep["epsg"] == 7415 and rep["transform"]
    assert rep["duplicates"] == 0 and rep["orphans"] == 0
    info = "\n".join(rep["info"])
    assert "Building (9)" in info and "BuildingPart (2)" in info and "LoD = ['2.2']" in info
    assert "semantics surfaces = ['GroundSurface', 'RoofSurface', 'WallSurface']" in info
    np.testing.assert_allclose(rep["computed"], rep["bbox"])


def test_vertices_a_millimetre_apart_are_one_vertex():
    """Readers snap points within 1 mm (val3dity: "consecutive points the same"), so the pool makes
    quantised vertices one unit apart one vertex, for every face that uses either, and a face whose
    two corners merge loses the repeated one."""
    from arcpro_geo.export.cityjson import VertexPool, _ring

    pool = VertexPool({"translate": [0.0, 0.0, 0.0], "scale": [0.001, 0.001, 0.001]})
    a = pool.add((1000, 2000, 3000))
    assert pool.add((1001, 2000, 3000)) == a and pool.add((999, 2001, 2999)) == a
    assert pool.add((1002, 2000, 3000)) != a  # 2 mm: a vertex of its own
    q = np.array([[0, 0, 0], [5000, 0, 0], [5001, 0, 0], [5000, 4000, 0]])
    ring = _ring([0, 1, 2, 3], q, pool)
    assert len(ring) == 3 and len(set(ring)) == 3
