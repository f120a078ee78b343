"""Assignment and tiles: streamed == whole-file, Delft counts, CRS errors, SfM, tile borders."""

import numpy as np
import pytest
import shapely

from arcpro_geo.tiling import (MissingCRSError, NoOverlapError, TilingOptions, TilingPlan, iter_building_tiles,
                               tile_buildings)
from arcpro_geo.tiling.synthetic import make_scene, write_scene_footprints, write_scene_laz

from needs import needs_shared, shared_path

DELFT_LAZ = [shared_path("delft/ahn3_cropped_1.laz"), shared_path("delft/ahn3_cropped_2.laz")]
DELFT_FP = shared_path("delft/bgt_pand.sqlite")
needs_data = needs_shared("delft")
RD = "EPSG:28992"


@pytest.fixture(scope="module")
def delft():
    return tile_buildings(DELFT_LAZ, DELFT_FP, TilingOptions(points_crs=RD))


@needs_data
def test_delft_counts_are_plausible(delft):
    tiles, summary = delft
    assert summary.counts() == {"ok": 160} and summary.selection == "auto: classes=6"
    assert summary.n_points_read == 640510 + 208432
    n = np.array([t.stats.class_count(6) for t in tiles])
    assert (n == np.array([t.n_points for t in tiles])).all()
    assert 350 <= np.median(n) <= 400 and n.min() >= 30 and n.max() == 8112
    # 153 footprints lie inside one file; the 7 across the x = 85000 file border get points from both
    border = [t for t in tiles if t.footprint.polygon.bounds[0] < 85000 < t.footprint.polygon.bounds[2]]
    assert len(border) == 7 and all(t.stats.n_files == 2 for t in border)
    assert sum(t.stats.n_files == 1 for t in tiles) == 153
    assert all(t.stats.extent == "inside" for t in tiles)
    # ground from class-2 ring points, near NAP 0 in old Delft; local z is height above it
    assert all(t.ground.method == "ground_class_ring_median" for t in tiles)
    gz = np.array([t.ground_z for t in tiles])
    assert np.all((gz > -2) & (gz < 3))
    t = max(tiles, key=lambda t: t.n_points)
    assert t.xyz_local.dtype == np.float32 and t.origin.dtype == np.float64
    assert np.percentile(t.xyz_local[:, 2], 90) > 5  # roofs stand metres above the ground
    np.testing.assert_allclose(t.xyz_world()[:, :2].mean(0), t.footprint.polygon.centroid.coords[0], atol=5)


@needs_data
def test_chunked_equals_whole_file(delft):
    tiles, _ = delft
    small, _ = tile_buildings(DELFT_LAZ, DELFT_FP, TilingOptions(points_crs=RD, chunk_size=37_123))
    assert [t.id for t in small] == [t.id for t in tiles]
    for a, b in zip(tiles, small):
        np.testing.assert_array_equal(a.xyz_local, b.xyz_local)
        np.testing.assert_array_equal(a.classification, b.classification)
        assert a.ground == b.ground


@needs_data
def test_missing_crs_is_a_clear_error():
    with pytest.raises(MissingCRSError) as e:
        TilingPlan.prepare(DELFT_LAZ, DELFT_FP)
    msg = str(e.value)
    assert "ahn3_cropped_1.laz has no CRS record" in msg and "--points-crs EPSG:28992" in msg


@needs_data
def test_wrong_crs_reports_both_extents():
    with pytest.raises(NoOverlapError) as e:  # UTM 31N: the same numbers, somewhere else
        TilingPlan.prepare(DELFT_LAZ, DELFT_FP, TilingOptions(points_crs="EPSG:32631"))
    msg = str(e.value)
    assert "points [84808.30, 447412.80, 85072.30, 447641.30] in EPSG:32631" in msg
    assert "footprints [84825.87, 447456.72, 85056.51, 447624.07] in EPSG:28992" in msg
    assert "after reprojection" in msg and "bgt_pand.sqlite" in msg


@needs_shared("amsterdam")
def test_footprints_without_points_are_reported():
    ams = shared_path("amsterdam")
    tiles, summary = tile_buildings(sorted(ams.glob("*.laz")), ams / "bag_buildings_demo.gpkg",
                                    TilingOptions(points_crs=RD))
    assert len(summary.footprints) == 31
    outside = [s for s in summary.footprints if s.extent == "outside"]
    assert outside and all(s.status == "no_points" and s.reason == "outside_cloud" and s.n_points == 0
                           for s in outside)
    touching = [s for s in summary.footprints if s.extent != "outside"]
    assert 9 + 13 - 2 <= len(touching) <= 9 + 13  # "9 and 13 touch the tiles"
    assert {t.id for t in tiles} == {s.id for s in summary.footprints if s.status == "ok"}
    assert summary.counts()["ok"] + summary.counts()["no_points"] == 31


@pytest.fixture(scope="module")
def scene_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene")
    scene = make_scene(3, seed=3)
    return scene, d, write_scene_laz(scene, d / "s.laz", 150_000, seed=3), write_scene_footprints(scene, d / "f.gpkg")


def test_synthetic_scene_ground_heights_and_crs_from_file(scene_files):
    scene, d, laz, fp = scene_files
    tiles, summary = tile_buildings([laz], fp)  # CRS read from the LAZ's WKT record
    assert summary.crs == RD and len(tiles) == 9
    for t in tiles:
        b = next(b for b in scene.buildings if b.id == t.id)
        assert t.ground_z == pytest.approx(float(scene.ground_z((b.x0 + b.x1) / 2, 0)), abs=0.1)
        assert np.percentile(t.xyz_local[:, 2], 50) == pytest.approx(b.height_m, abs=0.1)


def test_footprints_in_wgs84_are_reprojected(scene_files):
    scene, d, laz, fp = scene_files
    ref, _ = tile_buildings([laz], fp)
    wgs = write_scene_footprints(scene, d / "wgs.geojson", crs="EPSG:4326")
    got, _ = tile_buildings([laz], wgs)
    assert [t.id for t in got] == [t.id for t in ref]
    for a, b in zip(ref, got):  # footprints move by < 1 cm: only boundary points may differ
        assert abs(a.n_points - b.n_points) <= max(3, a.n_points // 500)


@pytest.mark.parametrize("ground_model, method", [("auto", "dtm_csf"), ("ring", "ring_percentile")])
def test_unclassified_sfm_cloud_uses_ground_percentile_and_height_rule(scene_files, ground_model, method):
    scene, d, _, fp = scene_files
    laz = write_scene_laz(scene, d / "sfm.laz", 150_000, seed=3, classified=False)
    tiles, summary = tile_buildings([laz], fp, TilingOptions(buffer_m=1.0, ground_model=ground_model))
    assert summary.selection.startswith("auto: no building class") and len(tiles) == 9
    assert summary.ground_model == (None if ground_model == "ring" else "csf")
    for t in tiles:
        b = next(b for b in scene.buildings if b.id == t.id)
        assert t.ground.method == method
        assert t.ground_z == pytest.approx(float(scene.ground_z((b.x0 + b.x1) / 2, 0)), abs=0.25)
        # ground and low clutter removed (the terrain model measures each point against the ground under
        # it, the local frame against the ring's median: on the 0.5 % slope they differ by centimetres)
        assert t.xyz_local[:, 2].min() > (1.0 if ground_model == "ring" else 0.8)
        assert np.median(t.xyz_local[:, 2]) == pytest.approx(b.height_m, abs=0.3)
    # the same points as a plain XYZ text file (no classes at all) give the same buildings
    import laspy

    las = laspy.read(laz)
    xyz = d / "sfm.xyz"
    np.savetxt(xyz, np.column_stack([las.x, las.y, las.z]), fmt="%.3f")
    txt, _ = tile_buildings([xyz], fp, TilingOptions(points_crs=RD, buffer_m=1.0, ground_model=ground_model))
    assert [t.n_points for t in txt] == [t.n_points for t in tiles]


def test_tile_passes_partition_the_buildings(scene_files):
    _, _, laz, fp = scene_files
    opts = TilingOptions(tile_size_m=25.0)  # smaller than the 30 m street grid: many border cases
    plan = TilingPlan.prepare([laz], fp, opts)
    grid = plan.tiles()
    assert sum(len(v) for v in grid.values()) == 9 and len(grid) > 1
    whole = {t.id: t for t in plan.iter_building_tiles()}
    seen = []
    for key in grid:
        part = list(plan.iter_building_tiles(tiles=[key]))
        assert {t.tile for t in part} == {key}
        seen += part
    assert sorted(t.id for t in seen) == sorted(whole)  # each building exactly once, whole
    for t in seen:
        np.testing.assert_array_equal(t.xyz_local, whole[t.id].xyz_local)
    crossing = [t for t in seen if not shapely.box(t.tile[0] * 25.0, t.tile[1] * 25.0, (t.tile[0] + 1) * 25.0,
                                                   (t.tile[1] + 1) * 25.0).contains(t.footprint.polygon)]
    assert crossing  # some buildings straddle tile borders and still come out whole


def test_buffer_band_never_steals_points_from_a_neighbour(tmp_path):
    import geopandas
    import laspy

    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 20, 20_000), rng.uniform(0, 10, 20_000)
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales, header.offsets = np.array([1e-3] * 3), np.zeros(3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = x, y, np.full_like(x, 5.0)
    las.classification = np.full(x.shape, 6, np.uint8)
    las.write(tmp_path / "p.las")
    gdf = geopandas.GeoDataFrame({"id": ["A", "B"]}, geometry=[shapely.box(2, 2, 10, 8), shapely.box(10, 2, 18, 8)],
                                 crs=RD)
    gdf.to_file(tmp_path / "f.gpkg")
    tiles, _ = tile_buildings([tmp_path / "p.las"], tmp_path / "f.gpkg", TilingOptions(points_crs=RD, buffer_m=1.0))
    a, b = tiles
    ax, bx = a.xyz_world()[:, 0], b.xyz_world()[:, 0]
    core_a, core_b = shapely.box(2, 2, 10, 8), shapely.box(10, 2, 18, 8)
    assert not shapely.contains_xy(core_b, ax, a.xyz_world()[:, 1]).any()  # never inside the neighbour
    assert not shapely.contains_xy(core_a, bx, b.xyz_world()[:, 1]).any()
    assert ax.min() < 2.0 and bx.max() > 18.0  # the outer bands are kept
    stored = laspy.read(tmp_path / "p.las")  # the millimetre grid actually written
    lx, ly = np.asarray(stored.x), np.asarray(stored.y)
    band_a = shapely.contains_xy(shapely.buffer(core_a, 1.0), lx, ly)  # same arc approximation
    expected = band_a & ~shapely.contains_xy(core_b, lx, ly)
    assert a.n_points == int(expected.sum())
