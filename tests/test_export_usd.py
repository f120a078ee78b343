"""USD city stages: pxr.UsdValidation finds no error, programs and world positions survive a
reopen, coordinates stay exact despite float32 points, tiles are payloads."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from arcpro_geo.export.records import CityMeta
from arcpro_geo.export.read_usd import read_usd, subset_usd
from arcpro_geo.export.usd import prim_name, validate_stage, write_usd
from pxr import Sdf, Usd, UsdGeom
from test_export_fixtures import fixture_records

META = CityMeta(crs="EPSG:7415", title="fixture city", model_id="test-model")


@pytest.mark.parametrize("tiles,suffix", [(False, "usda"), (True, "usda"), (True, "usdc")])
def test_stage_is_valid_and_round_trips(tmp_path, tiles, suffix):
    records = fixture_records()
    path = write_usd(records, META, tmp_path / f"city.{suffix}", tiles=tiles)
    errors = validate_stage(path)
    assert errors == [], [(e.GetName(), e.GetMessage()) for e in errors]
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/City")
    assert stage.GetRootLayer().customLayerData["arcpro:crs"] == "EPSG:7415"
    back = {b.id: b for b in read_usd(path)}
    assert list(back) == [r.id for r in records]
    for r in records:
        b = back[r.id]
        assert b.program == r.program
        assert b.attributes["verdict"] == r.verdict
        if r.model is None:
            assert b.points is None
            continue
        # float32 local points + double translate: world positions within 0.1 mm at 10^5 m
        np.testing.assert_allclose(b.points, r.model.vertices, rtol=0, atol=1e-4)
        np.testing.assert_array_equal(b.faces, r.model.faces)
        assert list(b.surface_type) == [("ground", "wall", "roof")[k] for k in r.model.face_kind]
        np.testing.assert_array_equal(b.face_layer, r.model.face_layer)
        assert b.attributes["layerCount"] == len(r.program.layers)
        assert b.attributes["heights"] == [l.h for l in r.program.layers]
        assert b.attributes["maxHeight"] == r.program.max_height
    if tiles:
        assert sorted(p.name for p in (tmp_path / "tiles").iterdir()) == ["t_0_0.usdc", "t_1_0.usdc"]


def test_unloaded_stage_still_has_programs(tmp_path):
    records = fixture_records()
    path = write_usd(records, META, tmp_path / "city.usda", tiles=True)
    back = read_usd(path, load=False)
    assert [b.program for b in back] == [r.program for r in records]
    assert all(b.points is None for b in back)  # meshes are in the payloads


def test_validator_catches_a_broken_stage(tmp_path):
    """The validation really runs: a stage without upAxis/metersPerUnit fails it."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "bad.usda"))
    UsdGeom.Mesh.Define(stage, "/M")
    stage.GetRootLayer().Save()
    assert validate_stage(tmp_path / "bad.usda")


def test_prim_names_are_valid_and_unique():
    taken: set[str] = set()
    names = [prim_name(i, taken) for i in ["NL.IMBAG.1", "NL-IMBAG-1", "3dbag/x", "é"]]
    assert len(set(names)) == 4 and all(Sdf.Path.IsValidIdentifier(n) for n in names)


def test_subset_keeps_only_matching_buildings(tmp_path):
    records = fixture_records()
    path = write_usd(records, META, tmp_path / "city.usda", tiles=True)
    keep = {records[2].id, "skip me"}
    out = subset_usd(path, tmp_path / "sub.usda", keep)
    assert validate_stage(out) == []
    back = read_usd(out)
    assert {b.id for b in back} == keep
    np.testing.assert_allclose(next(b for b in back if b.id == records[2].id).points, records[2].model.vertices, atol=1e-4)


def test_schema_is_registered_in_a_fresh_process(tmp_path):
    code = ("import arcpro_geo.export.usd as u; from pxr import Usd; "
            "d = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition('ArcProProgramAPI'); "
            "print(sorted(d.GetPropertyNames()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert "arcpro:programJson" in out.stdout and "arcpro:maxHeight" in out.stdout
