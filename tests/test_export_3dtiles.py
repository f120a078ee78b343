"""3D Tiles 1.1 output: the tileset's hierarchy and files, where it puts the buildings on the globe
(every vertex reprojected independently with pyproj lands within a centimetre of where the tileset
puts it, read back the way the specification says a client must: glTF node, Y-up -> Z-up, tile
transforms), the features' metadata, and the errors. Real clients (glTF validator, loaders.gl,
CesiumJS in Chromium) are in ``test_3dtiles_clients.py``."""
from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pyproj
import pytest

from arcpro_geo.export import write_outputs
from arcpro_geo.export import tiles3d
from arcpro_geo.export.ecef import EcefPlacement, PlacementError
from arcpro_geo.export.records import CityMeta, record_attributes
from arcpro_geo.export.run_dir import write_run_programs
from test_export_fixtures import fixture_records
from tiles3d_read import read_tileset, walk

META = CityMeta(crs="EPSG:28992", title="fixture city", model_id="test-model")


def _write(tmp_path, records=None, meta=META) -> Path:
    return write_outputs(fixture_records() if records is None else records, meta, tmp_path, "3dtiles")["3dtiles"]


def _corners(record) -> np.ndarray:
    return record.model.vertices[record.model.faces].reshape(-1, 3)


def test_every_vertex_lands_where_pyproj_puts_it(tmp_path):
    path = _write(tmp_path)
    placed = read_tileset(path)
    modelled = [r for r in fixture_records() if r.has_geometry]
    assert sorted(placed) == sorted(r.id for r in modelled)  # skipped / failed buildings have no geometry
    to_ecef = pyproj.Transformer.from_crs("EPSG:28992", "EPSG:4978", always_xy=True)
    for r in modelled:
        want = np.stack(to_ecef.transform(*_corners(r).T), axis=1)
        err = np.linalg.norm(placed[r.id]["ecef"] - want, axis=1)
        assert err.max() < 0.01, (r.id, err.max())  # metres


def test_up_is_up_and_the_root_frame_is_east_north_up(tmp_path):
    doc = json.loads(_write(tmp_path).read_text())
    m = np.array(doc["root"]["transform"]).reshape(4, 4).T
    origin = np.array(doc["asset"]["extras"]["arcpro_origin"])
    lon, lat, h = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(*m[:3, 3])
    want = pyproj.Transformer.from_crs("EPSG:28992", "EPSG:4326", always_xy=True).transform(*origin[:2])
    assert (lon, lat) == pytest.approx(want, abs=1e-7) and h == pytest.approx(origin[2], abs=1e-3)
    up = m[:3, 3] / np.linalg.norm(m[:3, 3])
    assert np.dot(m[:3, 2], up) > 0.999  # the frame's z is (nearly geocentric) up
    assert m[:3, 1][2] > 0.5  # y points north (towards the pole: ECEF +z at 52 degrees N)
    np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-12)
    placed = read_tileset(Path(tmp_path) / "3dtiles" / "tileset.json")
    for r in fixture_records():
        if r.has_geometry:  # heights in the local frame: ground at ground_z, roof at its top
            local = (placed[r.id]["ecef"] - m[:3, 3]) @ m[:3, :3]
            assert local[:, 2].max() - local[:, 2].min() == pytest.approx(np.ptp(r.model.vertices[:, 2]), abs=0.02)


def test_features_carry_the_building_attributes(tmp_path):
    placed = read_tileset(_write(tmp_path))
    for r in fixture_records():
        if not r.has_geometry:
            continue
        row = placed[r.id]["row"]
        attrs = record_attributes(r)
        assert all(row[k] is None for k in set(row) - set(attrs) - {"id"})  # a missing value is noData
        for key, value in attrs.items():
            want = json.dumps(list(value)) if isinstance(value, (list, tuple)) else value
            assert row[key] == (pytest.approx(want) if isinstance(want, float) else want), key
        assert row["fit_rmse"] == pytest.approx(r.fit_rmse)
        assert placed[r.id]["tile"] == f"tiles/{r.tile}.glb"  # content tiles follow the run's tiles


def test_geometric_error_hierarchy(tmp_path, monkeypatch):
    monkeypatch.setattr(tiles3d, "MAX_BUILDINGS", 1)  # one building per content tile: 7 leaves, a tree of depth 2
    path = _write(tmp_path)
    doc = json.loads(path.read_text())
    assert doc["asset"]["version"] == "1.1" and doc["geometricError"] >= doc["root"]["geometricError"] > 0
    leaves, depth = [], {}

    def check(tile, level=0):
        depth[level] = depth.get(level, 0) + 1
        c, h = np.array(tile["boundingVolume"]["box"][:3]), np.array(tile["boundingVolume"]["box"][3:]).reshape(3, 3)
        for child in tile.get("children", []):
            assert child["geometricError"] < tile["geometricError"]
            cc, ch = np.array(child["boundingVolume"]["box"][:3]), np.array(child["boundingVolume"]["box"][3:]).reshape(3, 3)
            assert np.all(cc - np.abs(ch).sum(0) >= c - np.abs(h).sum(0) - 1e-6)  # child box inside parent box
            assert np.all(cc + np.abs(ch).sum(0) <= c + np.abs(h).sum(0) + 1e-6)
            check(child, level + 1)
        if "content" in tile:
            assert tile["geometricError"] == 0 and "children" not in tile
            leaves.append(tile["content"]["uri"])
        else:
            assert tile["refine"] == "ADD" and len(tile["children"]) <= tiles3d.FANOUT

    check(doc["root"])
    assert len(leaves) == 7 and len(set(leaves)) == 7 and max(depth) == 2
    assert sorted(p.name for p in (path.parent / "tiles").iterdir()) == sorted(Path(u).name for u in leaves)
    assert len(read_tileset(path)) == 7  # each building once


def test_compound_crs_without_geoid_grid_is_placed_and_says_so(tmp_path):
    path = _write(tmp_path, meta=CityMeta(crs="EPSG:7415"))
    doc = json.loads(path.read_text())
    flat = json.loads(_write(tmp_path / "flat").read_text())
    np.testing.assert_allclose(doc["root"]["transform"], flat["root"]["transform"], atol=1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # PROJ's missing-grid warning
        best = pyproj.transformer.TransformerGroup("EPSG:7415", "EPSG:4978").best_available
    if not best:
        assert "nlgeo2018" in doc["asset"]["extras"]["height_note"]


def test_no_crs_is_an_error_and_an_empty_city_a_tileset(tmp_path):
    with pytest.raises(PlacementError, match="need the city's CRS"):
        _write(tmp_path, meta=CityMeta(crs=None))
    empty = [r for r in fixture_records() if not r.has_geometry]
    doc = json.loads(_write(tmp_path / "empty", records=empty).read_text())
    assert "content" not in doc["root"] and "children" not in doc["root"]
    assert doc["asset"]["extras"]["buildings"] == 0 and doc["asset"]["extras"]["buildings_without_geometry"] == 2


def test_placement_frame_matches_enu_of_pyproj():
    p = EcefPlacement.at("EPSG:28992", [85000.0, 447000.0, 0.0])
    moved = p.to_local(np.array([[85000.0, 447000.0, 0.0], [85000.0, 447000.0, 10.0]]))
    np.testing.assert_allclose(moved[0], 0, atol=1e-6)
    # z of the CRS is the frame's up (to 0.15 mm in 10 m: Bessel's and WGS 84's normals differ a little)
    np.testing.assert_allclose(moved[1], [0, 0, 10], atol=1e-3)


def test_export_cli_without_crs_says_what_to_do(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    write_run_programs(fixture_records(), CityMeta(crs=None), run / "programs.jsonl")
    exe = Path(sys.executable).with_name("arcpro")
    proc = subprocess.run([str(exe), "export", str(run), "--formats", "3dtiles"], capture_output=True, text=True)
    assert proc.returncode == 2 and "pass --crs" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    proc = subprocess.run([str(exe), "export", str(run), "--formats", "3dtiles", "--crs", "EPSG:28992"],
                          capture_output=True, text=True)
    assert proc.returncode == 1, proc.stderr  # 1: the fixture has a failed building
    assert len(read_tileset(run / "export" / "3dtiles" / "tileset.json")) == 7
