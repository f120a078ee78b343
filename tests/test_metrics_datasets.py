"""Reference datasets (real Den Haag / Rotterdam LOD2, AHN3 clouds) and the sparse-sampling protocol."""
import json

import numpy as np
import pytest
import trimesh

from arcpro_geo.compiler.types import GROUND, ROOF, WALL
from arcpro_geo.bench.datasets import (
    SharedDataMissing,
    load_building_clouds,
    load_reference_dataset,
    read_reference_buildings,
    shared_data_root,
    triangulate_polygon_3d,
)
from arcpro_geo.metrics.sampling import SparseSampling
from needs import needs_shared, shared_data


@pytest.fixture(scope="module")
def denhaag():
    shared_data("lod2/DenHaag_01.city.json")
    return load_reference_dataset("denhaag")


def test_shared_data_root_order_and_error(tmp_path, monkeypatch):
    """$ARCPRO_SHARED_DATA alone when set; else ../shared/data beside the current directory, then
    beside the checkout; absent everywhere: an error that names where it looked."""
    data = tmp_path / "shared" / "data"
    data.mkdir(parents=True)
    monkeypatch.setenv("ARCPRO_SHARED_DATA", str(data))
    assert shared_data_root() == data
    monkeypatch.setenv("ARCPRO_SHARED_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(SharedDataMissing, match="nowhere.*ARCPRO_SHARED_DATA points to a missing folder"):
        shared_data_root()
    monkeypatch.delenv("ARCPRO_SHARED_DATA")
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    assert shared_data_root() == data  # ../shared/data from the current directory comes first
    monkeypatch.chdir(tmp_path)
    import arcpro_geo.bench.datasets as ds

    monkeypatch.setattr(ds, "_checkout_root", lambda: tmp_path / "x" / "repo")
    with pytest.raises(SharedDataMissing) as e:
        shared_data_root()
    msg = str(e.value)
    assert str(tmp_path.parent / "shared" / "data") in msg and str(tmp_path / "x" / "shared" / "data") in msg
    monkeypatch.setattr(ds, "_checkout_root", lambda: work)  # a checkout at tmp/work: ../shared/data
    assert shared_data_root() == data


def test_triangulate_square_with_hole_in_vertical_plane():
    # a 4 x 4 wall in the x-z plane with a 2 x 2 window: area 12
    v = np.array([[0, 0, 0], [4, 0, 0], [4, 0, 4], [0, 0, 4], [1, 0, 1], [1, 0, 3], [3, 0, 3], [3, 0, 1]], float)
    tri = triangulate_polygon_3d(v, [[0, 1, 2, 3], [4, 5, 6, 7]])
    t = v[tri]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    assert 0.5 * np.linalg.norm(n, axis=1).sum() == pytest.approx(12.0)
    assert (n[:, 1] < 0).all()  # same orientation as the exterior ring (normal -y)


def _box_cityjson(tmp_path, pitched=False):
    """A tiny CityJSON 2.0 file: one 10 x 10 x 5 Building with semantics, integer vertices."""
    top = 6000 if pitched else 5000
    verts = [[0, 0, 0], [10000, 0, 0], [10000, 10000, 0], [0, 10000, 0],
             [0, 0, 5000], [10000, 0, 5000], [10000, 10000, top], [0, 10000, top]]
    shell = [[[0, 3, 2, 1]], [[4, 5, 6, 7]], [[0, 1, 5, 4]], [[1, 2, 6, 5]], [[2, 3, 7, 6]], [[3, 0, 4, 7]]]
    doc = {"type": "CityJSON", "version": "2.0",
           "transform": {"scale": [0.001] * 3, "translate": [1000.0, 2000.0, 1.0]},
           "metadata": {"referenceSystem": "https://www.opengis.net/def/crs/EPSG/0/7415"},
           "CityObjects": {"b1": {"type": "Building", "geometry": [{
               "type": "Solid", "lod": "2.2", "boundaries": [shell],
               "semantics": {"surfaces": [{"type": "GroundSurface"}, {"type": "RoofSurface"}, {"type": "WallSurface"}],
                             "values": [[0, 1, 2, 2, 2, 2]]}}]}},
           "vertices": verts}
    path = tmp_path / "box.city.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("pitched", [False, True])
def test_read_synthetic_cityjson_box(tmp_path, pitched):
    ds = read_reference_buildings(_box_cityjson(tmp_path, pitched))
    (b,) = ds.buildings
    assert ds.crs == "EPSG:7415" and b.origin_m == (1005.0, 2005.0, 0.0)
    m = b.to_trimesh()
    assert m.is_watertight and m.volume > 0
    assert b.roof_class == ("pitched" if pitched else "flat")
    areas = b.area_by_kind_m2()
    assert areas[GROUND] == pytest.approx(100.0) and b.ground_z == pytest.approx(1.0)
    if not pitched:
        assert m.volume == pytest.approx(500.0) and areas[WALL] == pytest.approx(200.0)


def test_read_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_reference_buildings(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json"):
        read_reference_buildings(bad)
    with pytest.raises(ValueError, match="unknown reference dataset"):
        load_reference_dataset("atlantis")


def test_denhaag_reference(denhaag):
    assert len(denhaag) == 844 and not denhaag.skipped and denhaag.crs == "EPSG:7415"
    watertight = np.mean([trimesh.Trimesh(b.vertices_m, b.faces).is_watertight for b in denhaag.buildings])
    assert watertight > 0.95
    assert all(b.to_trimesh().volume > 0 for b in denhaag.buildings)
    # the data README: about 64 % of the roofed parts are all-flat
    flags = [f for b in denhaag.buildings for f in b.part_flat if f is not None]
    assert len(flags) == 1990  # 1,653 BuildingParts + 337 single-part Buildings with own geometry
    assert 0.60 < np.mean(flags) < 0.68
    classes = {c: len(denhaag.by_roof_class(c)) for c in ("flat", "pitched", "none")}
    assert classes["flat"] + classes["pitched"] == 844 and classes["flat"] > 200
    # local frame: the buildings are centred on their xy box, heights stay NAP metres
    b = denhaag.buildings[0]
    assert np.abs(b.vertices_m[:, :2].max(axis=0) + b.vertices_m[:, :2].min(axis=0)).max() < 1e-6
    assert -5 < b.ground_z < 10 and set(np.unique(b.face_kind)) <= {GROUND, WALL, ROOF}


@needs_shared("lod2/rotterdam_subset.json")
def test_rotterdam_reference():
    ds = load_reference_dataset("rotterdam")
    assert len(ds) == 16
    assert all((b.face_kind == ROOF).any() and (b.face_kind == WALL).any() for b in ds.buildings)


@needs_shared("buildings")
def test_ahn_building_clouds():
    clouds = load_building_clouds(limit=3)
    assert [c.name for c in clouds] == ["0", "1", "2"]
    assert len(clouds[0].points_m) == 72 and np.isfinite(clouds[1].points_m).all()


def test_sparse_sampling_density_and_determinism(tmp_path):
    (b,) = read_reference_buildings(_box_cityjson(tmp_path)).buildings
    proto = SparseSampling(n_min=10, n_max=10_000, noise_m=0.0, density_m2=0.5)
    pts = proto.sample_building(b, seed=1)
    assert len(pts) == proto.target_count(300.0) == 600  # roof 100 m² + walls 200 m²
    assert np.array_equal(pts, proto.sample_building(b, seed=1))
    assert not np.array_equal(pts, proto.sample_building(b, seed=2))
    # on the surface, never on the ground, roofs favoured: roof share > its 1/3 area share
    assert trimesh.proximity.closest_point(b.to_trimesh(), pts)[1].max() < 1e-9
    on_roof = np.isclose(pts[:, 2], 6.0)
    assert not np.isclose(pts[:, 2], 1.0).any() and on_roof.mean() > 0.55
    # the protocol default clips to [200, 2000]
    assert SparseSampling().target_count(50.0) == 200 and SparseSampling().target_count(1e6) == 2000
    assert SparseSampling().target_count(20 * 777) == 777


def test_sparse_sampling_holes_and_noise(tmp_path):
    (b,) = read_reference_buildings(_box_cityjson(tmp_path)).buildings
    clean = SparseSampling(hole_fraction=0.0, noise_m=0.0, density_m2=0.3, n_max=10_000)
    holed = SparseSampling(hole_fraction=0.5, noise_m=0.0, density_m2=0.3, n_max=10_000)
    a, h = clean.sample_building(b, 3), holed.sample_building(b, 3)
    assert len(a) == len(h) == 1000
    # holes leave empty patches: the largest gap (farthest grid probe from any point) grows
    probe = trimesh.sample.sample_surface_even(b.to_trimesh(), 2000, seed=0)[0]
    probe = probe[probe[:, 2] > 1.5]
    gap = lambda p: np.linalg.norm(probe[:, None] - p[None], axis=2).min(axis=1).max()  # noqa: E731
    assert gap(h) > 1.5 * gap(a)
    noisy = SparseSampling(noise_m=0.2, density_m2=0.3, n_max=10_000).sample_building(b, 3)
    d = trimesh.proximity.closest_point(b.to_trimesh(), noisy)[1]
    assert 0.1 < np.sqrt(np.mean(d**2)) < 0.25
    with pytest.raises(ValueError):
        SparseSampling(hole_fraction=1.0)
