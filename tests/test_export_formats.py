"""CityGML 3.0, the GeoPackage/GeoParquet index, OBJ/GLB and write_outputs: every format written
from the same compiled programs and read back."""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from arcpro_geo.export import FORMATS, write_outputs
from arcpro_geo.export.citygml import NS, read_citygml, write_citygml
from arcpro_geo.export.index import read_index
from arcpro_geo.export.read_cityjson import program_from_attributes
from arcpro_geo.export.records import CityMeta
from arcpro_geo.export.write import parse_formats
from test_export_fixtures import fixture_records

META = CityMeta(crs="EPSG:7415", title="fixture city", model_id="test-model")


def test_citygml_is_namespaced_and_round_trips(tmp_path):
    records = fixture_records()
    path = write_citygml(records, META, tmp_path / "city.gml")
    root = ET.parse(path).getroot()  # well-formed
    assert root.tag == f"{{{NS['core']}}}CityModel"
    assert root.find(f"{{{NS['gml']}}}boundedBy/{{{NS['gml']}}}Envelope").get("srsName") == "EPSG:7415"
    ids = [e.get(f"{{{NS['gml']}}}id") for e in root.iter() if e.get(f"{{{NS['gml']}}}id")]
    assert len(ids) == len(set(ids))
    back = {b["id"]: b for b in read_citygml(path)}
    assert list(back) == [r.id for r in records]
    for r in records:
        b = back[r.id]
        assert b["program"] == r.program
        assert b["attributes"]["verdict"] == r.verdict
        if r.model is None:
            assert b["surfaces"] == []
            continue
        assert b["attributes"]["layers"] == len(r.program.layers)
        assert b["attributes"]["heights"] == [l.h for l in r.program.layers]
        assert len(b["surfaces"]) == len(r.model.surfaces)
        for s_in, s_out in zip(r.model.surfaces, b["surfaces"]):
            assert s_out.kind == s_in.kind and s_out.layer == r.program.layers[s_in.layer].name
            np.testing.assert_array_equal(s_out.exterior, r.model.vertices[list(s_in.exterior)])  # exact
            assert len(s_out.holes) == len(s_in.holes)
        # the solid's shell references every boundary polygon exactly once
        poly_ids = {e.get(f"{{{NS['gml']}}}id") for e in root.iter(f"{{{NS['gml']}}}Polygon")}
        assert all(ref[1:] in poly_ids for ref in b["solid_refs"])
        assert len(b["solid_refs"]) == len(set(b["solid_refs"])) == len(r.model.surfaces)


@pytest.mark.parametrize("fmt", ["gpkg", "parquet"])
def test_index_rows(tmp_path, fmt):
    records = fixture_records()
    path = write_outputs(records, META, tmp_path, fmt)[fmt]
    df = read_index(path)
    assert df.crs.to_epsg() == 7415
    assert list(df["id"]) == [r.id for r in records]
    for r, (_, row) in zip(records, df.iterrows()):
        assert row["verdict"] == r.verdict
        assert row.geometry.equals(r.footprint)
        if r.program is None:
            assert row["reason"] == r.reason and np.isnan(float(row["max_height"]))
            continue
        assert program_from_attributes({"program_json": row["program_json"]}) == r.program
        assert int(row["layers"]) == len(r.program.layers)
        assert row["max_height"] == pytest.approx(r.program.max_height)
        assert json.loads(row["heights"]) == [l.h for l in r.program.layers]
        assert row["fit_rmse"] == pytest.approx(r.fit_rmse)


def test_glb_and_obj_keep_names_and_positions(tmp_path):
    import trimesh

    records = fixture_records()
    out = write_outputs(records, META, tmp_path, ["glb", "obj"])
    scene = trimesh.load(out["glb"])
    origin = np.array(json.loads((tmp_path / "city.glb.origin.json").read_text())["origin"])
    modelled = [r for r in records if r.model is not None]
    assert sorted(scene.geometry) == sorted(r.id for r in modelled)
    for r in modelled:
        g = scene.geometry[r.id]
        np.testing.assert_allclose(np.asarray(g.vertices) + origin, r.model.vertices, atol=2e-3)  # float32
        assert len(g.faces) == len(r.model.faces)
    text = out["obj"].read_text()
    assert all(f"o {r.id}" in text for r in modelled) and "# origin 85000.000 446000.000" in text


def test_write_outputs_all_formats(tmp_path):
    out = write_outputs(fixture_records(), META, tmp_path, "all")
    assert set(out) == set(FORMATS)
    assert all(p.exists() and p.stat().st_size > 0 for p in out.values())


def test_format_names_are_checked():
    assert parse_formats("cityjson, USD,cityjson") == ["cityjson", "usd"]
    with pytest.raises(ValueError, match="unknown format.*known formats: cityjson"):
        parse_formats("cityjson,fbx")
