"""The streamed export: writers fed a one-shot iterator write the bytes they write from a list (and
the bytes of the whole-document builders), hold one building at a time, and ``arcpro run`` keeps
no building's model beyond the batch in hand. Counted with weak references, never timed."""
from __future__ import annotations

import dataclasses
import gc
import json
import sqlite3
import weakref

import numpy as np
import pytest
import shapely
from shapely import affinity

from arcpro_geo.export import write_outputs
from arcpro_geo.export import index as index_mod
from arcpro_geo.export import stream as stream_mod
from arcpro_geo.export.cityjson import build_cityjson, cityjsonseq_lines
from arcpro_geo.export.meshblob import decode_model, encode_model
from arcpro_geo.export.records import BuildingRecord, CityMeta
from test_export_fixtures import fixture_records

META = CityMeta(crs="EPSG:7415", title="stream city", model_id="test-model")
STREAMED = ("cityjson", "cityjsonseq", "usd", "gpkg", "obj")


def city_records(copies: int = 6) -> list[BuildingRecord]:
    """The fixture buildings (one with two parts, skipped and failed ones) repeated over a grid,
    in an order that puts neighbours far apart, plus exact duplicates on the same spot (their
    vertices are shared in CityJSON), over two tiles."""
    base = fixture_records()
    out = []
    spots = [(dx, dy) for dx in (0.0, 400.0, 800.0) for dy in (0.0, 400.0)][:copies]
    order = [k for pair in zip(spots[::2], spots[1::2][::-1]) for k in pair]
    for n, (dx, dy) in enumerate(order):
        for r in base:
            model = r.model
            if model is not None:
                model = dataclasses.replace(model, id=f"{r.id}-{n}", vertices=model.vertices + [dx, dy, 0.0])
            fp = affinity.translate(r.footprint, dx, dy) if r.footprint is not None else None
            out.append(dataclasses.replace(r, id=f"{r.id}-{n}", model=model, footprint=fp,
                                           tile="t1" if dx < 500 else "t2"))
    twin = next(r for r in out if r.has_geometry)
    out.append(dataclasses.replace(twin, id=twin.id + "-twin"))  # shares every vertex with its twin
    return out


def _files(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _gpkg_rows(path):
    with sqlite3.connect(path) as c:
        rows = c.execute("select * from buildings order by fid").fetchall()
        gtype = c.execute("select geometry_type_name, z from gpkg_geometry_columns").fetchall()
    return rows, gtype


def test_mesh_blob_round_trips_exactly():
    for r in fixture_records():
        if r.model is None:
            continue
        back = decode_model(encode_model(r.model), r.id, r.program)
        for name in ("vertices", "faces", "face_kind", "face_layer", "face_surface"):
            a, b = getattr(r.model, name), getattr(back, name)
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), name
        assert [dataclasses.astuple(s) for s in back.surfaces] == [dataclasses.astuple(s) for s in r.model.surfaces]
        assert back.lod == r.model.lod


def test_streamed_outputs_equal_those_of_a_list(tmp_path):
    records = city_records()
    listed = write_outputs(records, META, tmp_path / "list", "all")
    streamed = write_outputs(iter(records), META, tmp_path / "iter", "all")
    assert {k: v.name for k, v in listed.items()} == {k: v.name for k, v in streamed.items()}
    a, b = _files(tmp_path / "list"), _files(tmp_path / "iter")
    assert sorted(a) == sorted(b)
    assert not [k for k in b if ".spool" in k or ".part" in k or ".vertices" in k]  # temporaries removed
    for name in a:
        if name.endswith(".gpkg"):  # GeoPackage files carry their write time
            assert _gpkg_rows(tmp_path / "list" / name) == _gpkg_rows(tmp_path / "iter" / name)
        else:
            assert a[name] == b[name], name


def test_streamed_cityjson_is_the_whole_document(tmp_path):
    """The evicting vertex pool gives the whole-city pool's vertices and indices."""
    records = city_records()
    text = (write_outputs(iter(records), META, tmp_path, "cityjson,cityjsonseq")["cityjson"]).read_text()
    assert text == json.dumps(build_cityjson(records, META), separators=(",", ":"), ensure_ascii=False)
    doc = json.loads(text)
    assert len(doc["vertices"]) < sum(len(r.model.vertices) for r in records if r.has_geometry)  # shared
    seq = (tmp_path / "city.city.jsonl").read_text()
    assert seq == "".join(cityjsonseq_lines(list(records), META))


def test_streamed_usd_is_the_whole_stage(tmp_path):
    from pxr import Usd

    from arcpro_geo.export import usd as usd_mod

    records = city_records(2)
    for tiles in (False, True):
        path = usd_mod.write_usd(iter(records), META, tmp_path / f"t{tiles}" / "city.usda", tiles=tiles)
        stage = Usd.Stage.CreateInMemory(load=Usd.Stage.LoadNone)
        from pxr import UsdGeom

        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        summary = stream_mod.summarise(records)
        usd_mod._city_skeleton(stage, META, summary.usd_origin)
        taken: set[str] = set()
        for k, r in enumerate(records):  # the whole stage in memory, meshes inline or payload arcs only
            layers = usd_mod._TileLayers(tmp_path / "scratch", summary) if tiles else None
            usd_mod._author_building(stage, r, usd_mod.prim_name(r.id, taken), stream_mod.building_origin(r),
                                     layers, k)
        assert path.read_text() == stage.GetRootLayer().ExportToString()


def test_gpkg_in_chunks_equals_one_write(tmp_path, monkeypatch):
    records = city_records(2)
    one = write_outputs(records, META, tmp_path / "one", "gpkg")["gpkg"]
    monkeypatch.setattr(index_mod, "GPKG_CHUNK", 3)
    chunked = write_outputs(iter(records), META, tmp_path / "chunked", "gpkg")["gpkg"]
    assert _gpkg_rows(one) == _gpkg_rows(chunked)
    assert len(_gpkg_rows(one)[0]) == len(records)


def test_writers_hold_one_building_at_a_time(tmp_path, monkeypatch):
    """Every record the writers read (from the spool) is watched; at each read, how many of them
    are still alive: one building (and the GeoPackage's chunk), not the city."""
    monkeypatch.setattr(index_mod, "GPKG_CHUNK", 4)
    records = city_records()
    n = len(records)
    alive: weakref.WeakSet = weakref.WeakSet()
    peak = {}
    fmt = {"now": None}
    real_iter = stream_mod.RecordSpool.__iter__

    def watched(self):
        for r in real_iter(self):
            gc.collect()
            peak[fmt["now"]] = max(peak.get(fmt["now"], 0), len(alive))
            if r.model is not None:
                alive.add(r.model)
            yield r

    monkeypatch.setattr(stream_mod.RecordSpool, "__iter__", watched)

    def lazily():  # models made one at a time, as the run directory's records are
        for r in records:
            yield dataclasses.replace(r, model=None if r.model is None else decode_model(
                encode_model(r.model), r.id, r.program))

    for name in STREAMED:
        fmt["now"] = name
        alive.clear()
        write_outputs(lazily(), META, tmp_path / name, name)
    assert n > 30
    assert {k: v <= (4 if k == "gpkg" else 1) for k, v in peak.items()} == {k: True for k in STREAMED}, peak


def test_run_driver_keeps_no_models(tmp_path, monkeypatch):
    """``arcpro run`` records each model and lets it go: while it records, at most the batch in
    hand (one building: ``--batch-points 1``) is alive, however many buildings came before."""
    from arcpro_geo.processing.cli import main
    from arcpro_geo.processing.manifest import RunManifest
    from test_run_common import base_args, make_inputs, read_lines

    inputs = make_inputs(tmp_path / "in", n_side=4)
    alive: weakref.WeakSet = weakref.WeakSet()
    seen, peak = [0], [0]
    record = RunManifest.record

    def watched(self, result):
        record(self, result)
        if getattr(result, "model", None) is not None:
            alive.add(result.model)
            seen[0] += 1
        gc.collect()
        peak[0] = max(peak[0], len(alive))

    monkeypatch.setattr(RunManifest, "record", watched)
    out = tmp_path / "run"
    assert main(base_args(inputs, out, "--formats", "cityjson,usd,gpkg", "--batch-points", "1")) == 0
    assert seen[0] >= 10 and peak[0] <= 2, (seen, peak)
    doc = json.loads((out / "city.city.json").read_text())
    assert [l["id"] for l in read_lines(out)] == inputs["ids"]
    assert set(inputs["ids"]) <= set(doc["CityObjects"])  # every building exported
    with sqlite3.connect(out / "manifest.sqlite") as c:
        assert c.execute("select count(*) from meshes").fetchone()[0] == seen[0]


def test_streamed_glb_is_trimesh_whole_scene(tmp_path):
    from arcpro_geo.export import mesh as mesh_mod

    records = city_records()
    path = mesh_mod.write_glb(iter(records), META, tmp_path / "city.glb")
    scene, _ = mesh_mod.city_scene(records, META)
    extras = {"arcpro_origin": scene.metadata["arcpro_origin"], "arcpro_crs": META.crs, "title": META.title}

    def post(tree):
        tree["asset"].update(extras=extras)
        mesh_mod._z_up_root(tree)

    assert path.read_bytes() == scene.export(file_type="glb", tree_postprocessor=post)


def test_parquet_row_groups_equal_one_write(tmp_path, monkeypatch):
    import geopandas
    import pyarrow.parquet as pq

    records = city_records()
    whole = tmp_path / "whole.parquet"
    index_mod.index_frame(records, META).to_parquet(whole)  # the whole index at once
    one = write_outputs(iter(records), META, tmp_path / "one", "parquet")["parquet"]
    assert one.read_bytes() == whole.read_bytes()
    monkeypatch.setattr(index_mod, "PARQUET_ROW_GROUP", 4)
    grouped = write_outputs(iter(records), META, tmp_path / "grouped", "parquet")["parquet"]
    assert pq.ParquetFile(grouped).num_row_groups == -(-len(records) // 4)
    assert pq.read_schema(grouped) == pq.read_schema(whole)
    assert pq.read_schema(grouped).metadata == pq.read_schema(whole).metadata
    a, b = geopandas.read_parquet(whole), geopandas.read_parquet(grouped)
    assert a.equals(b) and list(a.dtypes) == list(b.dtypes)


@pytest.mark.parametrize("case", ["city", "no_geometry", "empty"])
def test_streamed_citygml_is_the_whole_document(tmp_path, case):
    import xml.etree.ElementTree as ET

    from arcpro_geo.export.citygml import build_citygml, write_citygml

    records = city_records(2)
    records = {"city": records, "no_geometry": [r for r in records if not r.has_geometry], "empty": []}[case]
    path = write_citygml(iter(records), META, tmp_path / "city.gml")
    whole = tmp_path / "whole.gml"
    tree = build_citygml(records, META)
    ET.indent(tree, space=" ")
    tree.write(whole, encoding="utf-8", xml_declaration=True)
    assert path.read_bytes() == whole.read_bytes()


@pytest.mark.parametrize("case", ["no_geometry", "empty"])
def test_streamed_cityjson_and_glb_of_cities_without_geometry(tmp_path, case):
    from arcpro_geo.export import mesh as mesh_mod

    records = [r for r in city_records(2) if not r.has_geometry] if case == "no_geometry" else []
    out = write_outputs(iter(records), META, tmp_path, "cityjson,usd,gpkg,obj")
    assert out["cityjson"].read_text() == json.dumps(build_cityjson(records, META), separators=(",", ":"),
                                                     ensure_ascii=False)
    assert len(_gpkg_rows(out["gpkg"])[0]) == len(records)
    scene, _ = mesh_mod.city_scene(records, META)
    with pytest.raises(ValueError, match="empty scene"):  # trimesh writes no GLB without geometry, as before
        scene.export(file_type="glb")
    with pytest.raises(ValueError, match="empty scene"):
        mesh_mod.write_glb(iter(records), META, tmp_path / "city.glb")


@pytest.mark.parametrize("one_shot", [False, True])
def test_program_attributes_are_computed_once_per_building_for_every_format(tmp_path, monkeypatch, one_shot):
    """The roof attributes sample each program on a grid; every writer stores them. Written in
    CityJSON, USD and the GeoPackage index, from a list or from a one-shot iterator (spooled), each
    building's are computed once, and the files are those written with them computed afresh."""
    import arcpro_geo.dsl.roofattrs as roofattrs

    records = city_records(2)
    with_program = sum(r.program is not None for r in records)
    calls = {"n": 0}
    real = roofattrs.roof_attributes

    def counted(program):
        calls["n"] += 1
        return real(program)

    monkeypatch.setattr(roofattrs, "roof_attributes", counted)
    source = (dataclasses.replace(r) for r in records) if one_shot else [dataclasses.replace(r) for r in records]
    paths = write_outputs(source, META, tmp_path / "once", "cityjson,usd,gpkg")
    assert calls["n"] == with_program
    fresh = {}
    for name in ("cityjson", "usd"):  # each format alone from fresh records: no shared cache
        fresh[name] = write_outputs([dataclasses.replace(r) for r in records], META, tmp_path / name, name)[name]
    for name in ("cityjson", "usd"):
        assert paths[name].read_bytes() == fresh[name].read_bytes(), name
