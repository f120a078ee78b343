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


def test_tile_files_do_not_collide(tmp_path):
    """Tile ids that only differ in a leading digit (Tf.MakeValidIdentifier maps both 339_1789 and
    439_1789 to _39_1789) get their own tile files."""
    import dataclasses

    from arcpro_geo.export.usd import tile_file_name

    taken: dict[str, str] = {}
    assert [tile_file_name(t, taken) for t in ("339_1789", "439_1789", "339_1789", "a/b", "a_b")] == \
        ["339_1789", "439_1789", "339_1789", "a_b", "a_b_2"]
    records = [r for r in fixture_records() if r.model is not None][:4]
    records = [dataclasses.replace(r, tile=("339_1789", "439_1789")[i % 2]) for i, r in enumerate(records)]
    path = write_usd(records, META, tmp_path / "city.usda")
    assert sorted(p.name for p in (tmp_path / "tiles").iterdir()) == ["339_1789.usdc", "439_1789.usdc"]
    assert validate_stage(path) == []
    back = {b.id: b for b in read_usd(path)}
    for r in records:
        np.testing.assert_allclose(back[r.id].points, r.model.vertices, atol=1e-4)


def test_blender_facing_layout(tmp_path):
    """The Mesh prim carries the building's prim name, user-facing attributes are userProperties
    custom attributes of convertible types, and surface types an int primvar."""
    from arcpro_geo.export.records import record_attributes

    records = fixture_records()
    path = write_usd(records, META, tmp_path / "city.usda", tiles=False)
    stage = Usd.Stage.Open(str(path))
    r = next(r for r in records if r.id.endswith("tower"))
    name = prim_name(r.id, set())
    prim = stage.GetPrimAtPath(f"/City/Buildings/{name}")
    assert prim.GetChild(name).IsA(UsdGeom.Mesh) and not prim.GetChild("Mesh")
    attrs = {a.GetName(): a for a in prim.GetAttributes() if a.GetName().startswith("userProperties:")}
    assert attrs["userProperties:id"].Get() == r.id and all(a.IsCustom() for a in attrs.values())
    assert set(attrs) == {"userProperties:id"} | {f"userProperties:{k}" for k in record_attributes(r)}
    assert attrs["userProperties:heights"].Get() == "[10.0, 12.5]"
    assert str(attrs["userProperties:layers"].GetTypeName()) == "int"
    st = UsdGeom.PrimvarsAPI(prim.GetChild(name)).GetPrimvar("arcpro:surfaceType")
    assert str(st.GetTypeName()) == "int[]" and sorted(set(st.Get())) == [0, 1, 2]
