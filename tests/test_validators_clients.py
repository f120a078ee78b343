"""What real clients make of our files: the Khronos glTF validator finds no error in any GLB we
write, and Blender (bpy 5.0, default import options) stands the GLB city upright with the right
extent and turns the USD stage into one object per building, named after it, with the building's
attributes as custom properties and no primvar it cannot convert."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from arcpro_geo.export import write_outputs
from arcpro_geo.export.records import CityMeta, record_attributes
from arcpro_geo.export.usd import prim_name
from test_export_fixtures import fixture_records
from validators import blender_import, validate_gltf

META = CityMeta(crs="EPSG:7415", title="fixture city", model_id="test-model")
pytestmark = pytest.mark.timeout(3600)


@pytest.fixture(scope="module")
def fixture_files(tmp_path_factory):
    out = tmp_path_factory.mktemp("fixture_city")
    return write_outputs(fixture_records(), META, out, "glb,usd")


def _no_errors(issues: dict) -> None:
    errors = [m for m in issues["messages"] if m["severity"] == 0]
    assert issues["numErrors"] == 0 and not errors, errors[:10]


def test_gltf_validator_fixture_city(fixture_files, gltf_validator):
    _no_errors(validate_gltf(gltf_validator, fixture_files["glb"]))


def test_gltf_validator_demo_and_delft(demo_run, delft_run, gltf_validator):
    for run in (demo_run, delft_run):
        _no_errors(validate_gltf(gltf_validator, run / "city.glb"))


def test_blender_stands_the_glb_city_upright(fixture_files, blender_python, tmp_path):
    scene, _ = blender_import(blender_python, "gltf", fixture_files["glb"], tmp_path)
    origin = np.array(json.loads(fixture_files["glb"].with_name("city.glb.origin.json").read_text())["origin"])
    modelled = [r for r in fixture_records() if r.model is not None]
    meshes = {k: o for k, o in scene["objects"].items() if o["type"] == "MESH"}
    assert sorted(meshes) == sorted(r.id for r in modelled)  # named by the building ids
    for r in modelled:
        lo, hi = np.array(meshes[r.id]["bounds"])
        np.testing.assert_allclose(lo, r.model.vertices.min(0) - origin, atol=2e-3)  # x east, y north, z up
        np.testing.assert_allclose(hi, r.model.vertices.max(0) - origin, atol=2e-3)


def _check_usd_in_blender(scene: dict, log: str, records) -> None:
    assert not re.search(r"cannot be converted", log), log[-3000:]
    objects = scene["objects"]
    for r in records:
        name = prim_name(r.id, set())
        assert name in objects, sorted(objects)[:20]
        obj = objects[name]
        assert obj["type"] == ("MESH" if r.has_geometry else "EMPTY")
        props = obj["props"]
        assert props["id"] == r.id
        for key, value in record_attributes(r).items():
            want = json.dumps(list(value)) if isinstance(value, (list, tuple)) else value
            assert props[key] == (pytest.approx(want) if isinstance(want, float) else want), key
        if r.has_geometry:
            assert {"arcpro:surfaceType", "arcpro:layer"} <= set(obj["face_attributes"])
            lo, hi = np.array(obj["bounds"])
            np.testing.assert_allclose(lo, r.model.vertices.min(0), atol=0.05)  # world CRS position
            np.testing.assert_allclose(hi, r.model.vertices.max(0), atol=0.05)
    assert not [k for k in objects if k == "Mesh" or k.startswith("Mesh.")]


def test_blender_usd_objects_are_buildings_with_their_attributes(fixture_files, blender_python, tmp_path):
    scene, log = blender_import(blender_python, "usd", fixture_files["usd"], tmp_path)
    _check_usd_in_blender(scene, log, fixture_records())


def test_blender_usd_of_the_demo_city(demo_run, blender_python, tmp_path):
    from arcpro_geo.export.run_dir import load_run

    records, _ = load_run(demo_run)
    scene, log = blender_import(blender_python, "usd", demo_run / "city.usda", tmp_path)
    _check_usd_in_blender(scene, log, records)
