"""The demo city: real files that read back, a scan that looks airborne, known hard cases, seeds."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from arcpro_geo.compiler import ROOF, compile_program
from arcpro_geo.dsl import Layer, Program, Roof, check_program
from arcpro_geo.synth import city as democity
from arcpro_geo.synth.city import CityConfig, load_demo_city, make_demo_city, read_truth

laspy = pytest.importorskip("laspy")
pyogrio = pytest.importorskip("pyogrio")

N, SEED = 16, 3


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    return make_demo_city(tmp_path_factory.mktemp("demo"), n_buildings=N, seed=SEED)


@pytest.fixture(scope="module")
def points(city):
    """All points of all tiles: xyz, class, tile index."""
    xyz, cls, tile = [], [], []
    for t, path in enumerate(city.laz_paths):
        las = laspy.read(path)
        xyz.append(np.column_stack([las.x, las.y, las.z]))
        cls.append(np.asarray(las.classification))
        tile.append(np.full(len(las.x), t))
    return np.concatenate(xyz), np.concatenate(cls), np.concatenate(tile)


@pytest.fixture(scope="module")
def footprints(city):
    df = pyogrio.read_dataframe(city.footprints_path, layer=city.footprints_layer)
    return df


def test_laz_files_read_back_as_las14_with_crs(city):
    assert len(city.laz_paths) == 2
    total = 0
    for path in city.laz_paths:
        with laspy.open(path) as f:
            h = f.header
            assert h.are_points_compressed and h.version == laspy.header.Version(1, 4) and h.point_format.id == 6
            assert np.allclose(h.scales, 0.001)
            assert h.parse_crs().to_epsg() == 28992
            assert h.creation_date == democity._SURVEY_DATE  # fixed, not today's date
            total += h.point_count
    assert total == city.n_points == sum(n for _, n in city.points_by_class)


def test_project_reader_finds_the_crs(city):
    from arcpro_geo.tiling.points import open_point_source

    for path in city.laz_paths:
        crs = open_point_source(path).info.crs
        assert crs is not None and crs.to_epsg() == 28992


def test_classes_and_where_they_lie(city, points, footprints):
    xyz, cls, _ = points
    assert {1, 2, 5, 6, 7} <= set(np.unique(cls).tolist())
    fps = shapely.union_all(footprints.geometry.values)
    b = cls == 6
    assert shapely.contains_xy(fps.buffer(0.25), xyz[b, 0], xyz[b, 1]).all()  # on roofs and walls
    g = cls == 2
    assert not shapely.contains_xy(fps.buffer(-0.25), xyz[g, 0], xyz[g, 1]).any()  # never under a building
    doc = json.loads(city.manifest_path.read_text())
    lo, hi = doc["ground_z_range"]
    assert 0.0 <= lo <= hi <= 6.0
    assert np.percentile(xyz[g, 2], 1) > -0.5 and np.percentile(xyz[g, 2], 99) < 6.5  # NAP-like terrain
    x0, y0, x1, y1 = city.bounds_xy
    assert 84900 < x0 < x1 < 86000 and 446900 < y0 < y1 < 448000  # RD New, near Delft


def test_roofs_dense_walls_sparse(city, points, footprints):
    xyz, cls, _ = points
    normal = {t.id for t in read_truth(city.truth_path) if t.case in ("normal", "tile_border")}
    dens = []
    for fid, geom in zip(footprints["id"], footprints.geometry.values):
        inner = geom.buffer(-0.5)
        if fid in normal and inner.area > 20:
            m = (cls == 6) & shapely.contains_xy(inner, xyz[:, 0], xyz[:, 1])
            dens.append(m.sum() / inner.area)
    assert 10.0 < np.median(dens) < 16.0  # nominal 12 pts/m², a little more where upper walls stand


def test_wall_density_follows_the_scan_angle():
    """A 20 x 10 x 10 m box: walls facing the strip get tan(scan angle) of the roof density, walls
    facing away get nothing, roofs the nominal density."""
    cfg = CityConfig()
    y_first = 447000.0
    box = [(85000.0, 447100.0), (85020.0, 447100.0), (85020.0, 447110.0), (85000.0, 447110.0)]
    b = democity._Building("b", Program(1.0, (Layer("L1", None, 10.0, tuple(box)),)), "single", Polygon(box), 0)
    xyz, wall = democity._building_points(b, y_first, np.random.default_rng(0), cfg)
    roof = xyz[~wall]
    assert abs(len(roof) / 200.0 - cfg.roof_density_m2) < 1.0
    south = wall & (np.abs(xyz[:, 1] - 447100.0) < 1e-6)  # faces the sensor at y = 447000
    north = wall & (np.abs(xyz[:, 1] - 447110.0) < 1e-6)
    expected = cfg.roof_density_m2 * 100.0 / cfg.flight_height_m  # rho * tan(angle), 100 m off the strip
    assert north.sum() == 0
    assert abs(south.sum() / 200.0 - expected) < 0.5 * expected
    assert south.sum() / 200.0 < 0.3 * cfg.roof_density_m2


@pytest.mark.parametrize("layers", [
    # podium with a tower: the podium roof under the tower is hidden
    (Layer("L1", None, 6.0, ((0, 0), (30, 0), (30, 20), (0, 20))), Layer("L2", "L1", 12.0, ((5, 5), (20, 5), (20, 15), (5, 15)))),
    # two overlapping roots of equal height: the shared roof counts once, inner walls are hidden
    (Layer("L1", None, 9.0, ((0, 0), (20, 0), (20, 20), (0, 20))), Layer("L2", None, 9.0, ((15, 5), (35, 5), (35, 15), (15, 15)))),
    # two towers side by side on a podium, different heights: their shared wall shows above the lower
    (Layer("L1", None, 4.0, ((0, 0), (30, 0), (30, 20), (0, 20))), Layer("L2", "L1", 10.0, ((0, 0), (15, 0), (15, 20), (0, 20))),
     Layer("L3", "L1", 16.0, ((15, 0), (30, 0), (30, 20), (15, 20)))),
    # a gable house with a dormer poking through its roof (roofs: see docs/compiler.md)
    (Layer("L1", None, 6.0, ((0, 0), (14, 0), (14, 9), (0, 9)), Roof("gable", 4.0, 0)),
     Layer("L2", "L1", 2.2, ((3, 0), (5.5, 0), (5.5, 2.5), (3, 2.5)), Roof("gable", 1.2, 1))),
    # a hip roof with a tower through it, and a shed annex touching the house
    (Layer("L1", None, 6.0, ((0, 0), (14, 0), (14, 9), (0, 9)), Roof("hip", 3.0)),
     Layer("L2", "L1", 9.0, ((10, 3), (12.5, 3), (12.5, 6), (10, 6)), Roof("pyramid", 2.0)),
     Layer("L3", None, 3.0, ((14, 2), (18, 2), (18, 7), (14, 7)), Roof("shed", 1.0, 1))),
])
def test_prism_sampling_equals_the_compiled_surface(layers):
    """Sampling the prisms and dropping points inside other prisms gives the compiled outer surface:
    every point lies on the compiled mesh, and roof points match its roof area."""
    trimesh = pytest.importorskip("trimesh")
    shift = np.array([85000.0, 447000.0])
    program = Program(2.0, layers).map_xy(lambda x, y: (x + shift[0], y + shift[1]))
    check_program(program)
    b = democity._Building("b", program, "x", democity._footprint(program), 0)
    cfg = CityConfig(roof_density_m2=15.0)
    xyz, wall = democity._building_points(b, 447000.0 - 80.0, np.random.default_rng(1), cfg)
    model = compile_program(program, "b")
    local = model.vertices - [*shift, 0.0]
    mesh = trimesh.Trimesh(local, model.faces, process=False)
    _, dist, _ = trimesh.proximity.closest_point(mesh, xyz - [*shift, 0.0])
    assert dist.max() < 1e-6
    tri = local[model.faces[model.face_kind == ROOF]]
    # the scan's density is per horizontal m² on a sloped roof (rho * n.r / r_z, n.r ~ n_z)
    roof_area = 0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2].sum()
    expected = cfg.roof_density_m2 * roof_area
    assert abs((~wall).sum() - expected) < 4 * math.sqrt(expected)


def test_footprints_valid_disjoint_and_match_truth(city, footprints):
    assert footprints.crs.to_epsg() == 28992
    geoms = footprints.geometry.values
    assert shapely.is_valid(geoms).all() and (shapely.get_type_id(geoms) == 3).all()
    tree = shapely.STRtree(geoms)
    pairs = tree.query(geoms, predicate="intersects")
    assert (pairs[0] == pairs[1]).all()  # each footprint meets only itself
    truth = read_truth(city.truth_path)
    assert list(footprints["id"]) == [t.id for t in truth] == list(city.ids)
    assert list(footprints["id"]) == [f"demo-{i:04d}" for i in range(1, N + 1)]
    assert {"status", "year_built", "area_m2"} <= set(footprints.columns)
    for t, g in zip(truth, geoms):
        roots = shapely.union_all([Polygon(l.contour) for l in t.program.roots()])
        assert abs(roots.area - g.area) < 1e-3 * g.area


def test_truth_programs_are_valid_world_programs(city):
    truth = read_truth(city.truth_path)
    assert len(truth) == N
    for t in truth:
        check_program(t.program)
        x, y = np.array([p for l in t.program.layers for p in l.contour]).mean(axis=0)
        assert 84900 < x < 86000 and 446900 < y < 448000
        assert 0.0 <= t.program.ground_z <= 6.0
        if t.case != "tiny_shed":
            fp = democity._footprint(t.program)
            side = max(np.ptp(np.asarray(fp.minimum_rotated_rectangle.exterior.coords), axis=0))
            assert 8.0 - 1e-6 <= side <= 40.0 * math.sqrt(2) + 1e-6


def test_hard_cases(city, points, footprints):
    xyz, cls, tile = points
    cases = dict(city.hard_cases)
    assert set(cases) == {"no_points", "tiny_shed", "tile_border"}
    doc = json.loads(city.manifest_path.read_text())
    assert doc["hard_cases"] == {k: list(v) for k, v in cases.items()}
    geom = dict(zip(footprints["id"], footprints.geometry.values))
    status = dict(zip(footprints["id"], footprints["status"]))
    assert 1 <= len(cases["no_points"]) <= 2
    for fid in cases["no_points"]:
        assert not shapely.contains_xy(geom[fid].buffer(0.2), xyz[:, 0], xyz[:, 1]).any()  # no returns at all
        assert status[fid] == "under construction"
    (shed,) = cases["tiny_shed"]
    assert geom[shed].area < 10.0
    n_shed = ((cls == 6) & shapely.contains_xy(geom[shed].buffer(0.1), xyz[:, 0], xyz[:, 1])).sum()
    assert 1 <= n_shed < 40
    (border,) = cases["tile_border"]
    inside = (cls == 6) & shapely.contains_xy(geom[border], xyz[:, 0], xyz[:, 1])
    assert set(tile[inside].tolist()) == {0, 1}
    x0, _, x1, _ = geom[border].bounds
    assert x0 < city.tile_split_x < x1


def test_manifest_and_reload(city):
    doc = json.loads(city.manifest_path.read_text())
    assert doc["seed"] == SEED and doc["crs"] == "EPSG:28992" and doc["n_buildings"] == N
    assert doc["files"]["points"] == ["points_1.laz", "points_2.laz"]
    assert load_demo_city(city.out_dir) == city


def test_same_seed_same_bytes_other_seed_other_city(city, tmp_path):
    again = make_demo_city(tmp_path / "again", n_buildings=N, seed=SEED)
    for a, b in zip(city.laz_paths, again.laz_paths):
        assert a.read_bytes() == b.read_bytes()
    assert city.truth_path.read_bytes() == again.truth_path.read_bytes()
    assert city.manifest_path.read_bytes() == again.manifest_path.read_bytes()
    other = make_demo_city(tmp_path / "other", n_buildings=N, seed=SEED + 1)
    assert other.laz_paths[0].read_bytes() != city.laz_paths[0].read_bytes()
    assert other.truth_path.read_bytes() != city.truth_path.read_bytes()


def test_one_tile_without_hard_cases(tmp_path):
    c = make_demo_city(tmp_path, n_buildings=5, seed=1, config=CityConfig(tiles=1, hard_cases=False))
    assert [p.name for p in c.laz_paths] == ["points_1.laz"] and c.tile_split_x is None and c.hard_cases == ()
    assert {t.case for t in read_truth(c.truth_path)} == {"normal"}


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="n_buildings"):
        make_demo_city(tmp_path, n_buildings=3)
    with pytest.raises(ValueError, match="tiles"):
        CityConfig(tiles=3)


def test_layout_rejects_a_placed_program_whose_roof_cannot_be_built(monkeypatch):
    """A placed program whose roof the construction refuses is rejected by the layout, which then
    tries another program (such a gable stopped a 150-building city with seed 0 before the
    compiler learnt to build it: tests/test_roofs.py)."""
    from types import SimpleNamespace

    from arcpro_geo.compiler import roofs
    from arcpro_geo.compiler.errors import CompileError
    from arcpro_geo.synth.city_layout import _valid

    good = Program(0.0, (Layer("L1", None, 4.0, ((0.0, 0.0), (8.0, 0.0), (8.0, 6.0), (0.0, 6.0)), Roof("gable", 2.0, 0)),))
    flat = Program(0.0, (Layer("L1", None, 4.0, ((0.0, 0.0), (8.0, 0.0), (8.0, 6.0), (0.0, 6.0))),))
    assert _valid(SimpleNamespace(program=good))

    def refuse(contour, roof):
        raise CompileError("roof_failed", "refused for the test")

    monkeypatch.setattr(roofs, "roof_shape", refuse)
    assert not _valid(SimpleNamespace(program=good))
    assert _valid(SimpleNamespace(program=flat))  # no roof to build
