"""The pass in groups of tiles (``TilingOptions.group_points``) gives exactly the pass over all tiles.

Same buildings in the same order, the same points in the same order, the same ground and stats,
the same summary and progress, on the demo city (two LAZ files, trees, cars, sloping streets, a
building cut by the file border) with tiny groups, with a buffer band (neighbours in other groups
keep their points), with the plain path, the CSF terrain model and the height rule; on text and
PLY files (read again by streaming and by slicing); on a mix of classified and unclassified files;
on a pass over some tiles; and on Delft. And the grouped pass holds fewer points at once (the
assigner's own count), while the later groups read only the blocks of the files that reach them.
"""
import dataclasses

import numpy as np
import pytest
import shapely

from arcpro_geo.tiling import TilingConfigError, TilingOptions, TilingPlan
from arcpro_geo.tiling.assign import PointAssigner
from arcpro_geo.tiling.points import open_point_source
from arcpro_geo.tiling.types import Footprint, PointChunk

from needs import needs_shared, shared_path

DELFT_LAZ = [shared_path("delft/ahn3_cropped_1.laz"), shared_path("delft/ahn3_cropped_2.laz")]
DELFT_FP = shared_path("delft/bgt_pand.sqlite")
RD = "EPSG:28992"


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    from arcpro_geo.synth.city import make_demo_city

    return make_demo_city(tmp_path_factory.mktemp("groups"), n_buildings=30, seed=1)


def _pass(points, footprints, tiles=None, **options):
    plan = TilingPlan.prepare(points, footprints, TilingOptions(**options))
    seen = []
    out = list(plan.iter_building_tiles(tiles=tiles, progress=lambda d, t: seen.append((d, t))))
    return out, plan.summary, plan.pass_stats, seen


def _assert_same(a, b):
    """Two passes gave the same buildings, points, order, ground, stats and summary."""
    ta, sa = a[0], a[1]
    tb, sb = b[0], b[1]
    assert [t.id for t in ta] == [t.id for t in tb]
    for x, y in zip(ta, tb):
        assert x.tile == y.tile and x.footprint == y.footprint
        np.testing.assert_array_equal(x.origin, y.origin)
        np.testing.assert_array_equal(x.xyz_local, y.xyz_local)
        assert (x.classification is None) == (y.classification is None)
        if x.classification is not None:
            np.testing.assert_array_equal(x.classification, y.classification)
        assert x.ground == y.ground and x.stats == y.stats
    assert dataclasses.replace(sa, elapsed_s=0.0) == dataclasses.replace(sb, elapsed_s=0.0)


def _grouped_vs_whole(points, footprints, group_points=1, tiles=None, **options):
    whole = _pass(points, footprints, tiles, group_points=0, **options)
    grouped = _pass(points, footprints, tiles, group_points=group_points, **options)
    _assert_same(whole, grouped)
    assert len(whole[2].groups) <= 1
    assert grouped[3] == whole[3]  # the same progress calls: 0 .. every point, once
    return whole, grouped


@pytest.mark.parametrize("options", [
    {},
    {"buffer_m": 2.0},  # a band reaching the neighbours: theirs are kept out, in whichever group they are
    {"buffer_m": 2.0, "assign": "exact"},
    {"ground_model": "csf", "classes": ()},  # terrain raster over the whole coverage, height rule
    {"chunk_size": 60_000},  # several chunks per file, blocks cut across chunks
], ids=["default", "buffer", "buffer-exact", "csf-height", "small-chunks"])
def test_tiny_groups_give_the_same_tiles(city, options):
    opts = dict(layer=city.footprints_layer, tile_size_m=50.0, **options)
    whole, grouped = _grouped_vs_whole(city.laz_paths, city.footprints_path, group_points=1, **opts)
    n = len(whole[1].footprints) - sum(s.status == "rejected" for s in whole[1].footprints)
    assert whole[2].groups == (n,)
    assert len(grouped[2].groups) == n  # group_points=1: every footprint is a group of its own
    assert len({t.tile for t in whole[0]}) > 4
    total = sum(f.n_points_header for f in whole[1].files)
    assert whole[3][-1] == (total, total)


def test_groups_of_whole_tiles_by_the_budget(city):
    opts = dict(layer=city.footprints_layer, tile_size_m=50.0)
    plan = TilingPlan.prepare(city.laz_paths, city.footprints_path, TilingOptions(**opts))
    est = plan.held_estimate(list(plan.footprints))
    budget = int(est.sum() / 4)
    whole, grouped = _grouped_vs_whole(city.laz_paths, city.footprints_path, group_points=budget, **opts)
    sizes = grouped[2].groups
    assert 3 <= len(sizes) <= 12 and sum(sizes) == sum(whole[2].groups)
    # the groups end at tile borders (no tile here is above the budget on its own)
    tiles_of = [t.tile for t in whole[0]]
    grid = plan.tiles()
    pos = {f.id: i for i, f in enumerate(plan.footprints)}
    assert max(est[[pos[i] for i in grid[k]]].sum() for k in grid) <= budget
    cuts = np.cumsum(sizes)[:-1]
    order = [fid for k in grid for fid in grid[k]]
    for c in cuts:
        assert plan.tile_of[order[c - 1]] != plan.tile_of[order[c]]
    assert tiles_of == sorted(tiles_of)


def test_the_grouped_pass_holds_fewer_points(city):
    """The assigner's count of held points (a footprint's own and its ring's): the whole pass holds
    every building's at once, a pass in about eight groups about an eighth of them."""
    opts = dict(layer=city.footprints_layer, tile_size_m=50.0)
    plan = TilingPlan.prepare(city.laz_paths, city.footprints_path, TilingOptions(**opts))
    budget = int(plan.held_estimate(list(plan.footprints)).sum() / 8)
    whole, grouped = _grouped_vs_whole(city.laz_paths, city.footprints_path, group_points=budget, **opts)
    held_all = whole[2].peak_points_held
    assert held_all >= sum(s.n_candidates for s in whole[1].footprints)  # everything at once
    assert len(grouped[2].groups) >= 5
    assert 0 < grouped[2].peak_points_held < 0.35 * held_all
    assert whole[2].n_points_reread == 0
    # the later groups read only the blocks that reach them, not every file again
    total = whole[3][-1][1]
    assert 0 < grouped[2].n_points_reread < 0.6 * (len(grouped[2].groups) - 1) * total


def test_a_pass_over_some_tiles_in_groups(city):
    opts = dict(layer=city.footprints_layer, tile_size_m=50.0, buffer_m=2.0)
    plan = TilingPlan.prepare(city.laz_paths, city.footprints_path, TilingOptions(**opts))
    keys = list(plan.tiles())[1::2]
    whole, grouped = _grouped_vs_whole(city.laz_paths, city.footprints_path, group_points=1, tiles=keys, **opts)
    assert {t.tile for t in grouped[0]} <= set(keys) and len(grouped[2].groups) > 3


def test_no_point_near_any_footprint_still_raises_after_the_groups(city, tmp_path):
    import geopandas

    far = geopandas.GeoDataFrame({"id": ["a", "b", "c"]}, crs=RD, geometry=[
        shapely.box(84993.5 + 300 * i, 447500, 85003.5 + 300 * i, 447510) for i in range(3)])
    # two points far apart: the extents overlap, but no point lies near a footprint
    import laspy
    import pyproj

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales, header.offsets = np.array([1e-3] * 3), np.array([84000.0, 446000.0, 0.0])
    header.add_crs(pyproj.CRS.from_user_input(RD))
    two = laspy.LasData(header)
    two.x, two.y, two.z = np.array([84990.0, 86000.0]), np.array([446990.0, 447600.0]), np.zeros(2)
    two.classification = np.full(2, 6, np.uint8)
    two.write(tmp_path / "wide.laz")
    far.to_file(tmp_path / "far.gpkg")
    from arcpro_geo.tiling import NoOverlapError

    for gp in (0, 1):
        plan = TilingPlan.prepare([tmp_path / "wide.laz"], tmp_path / "far.gpkg",
                                  TilingOptions(group_points=gp, ground_ring_m=0.0, ground_model="ring"))
        with pytest.raises(NoOverlapError, match="not one of the 2 points"):
            list(plan.iter_building_tiles())


def test_no_point_near_any_footprint_raises_before_the_terrain_model(tmp_path, monkeypatch):
    """Unclassified points that all lie far from the footprints: the error comes straight after
    the pass that gathered every footprint, before a terrain model (CSF over the cloud's whole
    extent takes minutes) is computed for a cloud that belongs elsewhere."""
    import geopandas
    import laspy
    import pyproj

    import arcpro_geo.tiling.plan as plan_mod
    from arcpro_geo.tiling import NoOverlapError

    far = geopandas.GeoDataFrame({"id": ["a", "b"]}, crs=RD, geometry=[
        shapely.box(85000.0 + 50 * i, 447000, 85010.0 + 50 * i, 447010) for i in range(2)])
    far.to_file(tmp_path / "far.gpkg")
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales, header.offsets = np.array([1e-3] * 3), np.array([84000.0, 446000.0, 0.0])
    header.add_crs(pyproj.CRS.from_user_input(RD))
    las = laspy.LasData(header)
    k = np.arange(40) % 10
    las.x = np.where(np.arange(40) < 20, 84900.0 + k, 85200.0 + k)
    las.y = np.where(np.arange(40) < 20, 446900.0 + k, 447100.0 + k)
    las.z = np.full(40, 2.0)  # class 0 everywhere: the terrain would come from CSF
    las.write(tmp_path / "corners.laz")

    def no_terrain(*a, **k):
        raise AssertionError("the terrain model was computed")

    monkeypatch.setattr(plan_mod, "ground_model", no_terrain)
    plan = TilingPlan.prepare([tmp_path / "corners.laz"], tmp_path / "far.gpkg", TilingOptions(ground_model="auto"))
    with pytest.raises(NoOverlapError, match="not one of the 40 points read from corners.laz"):
        list(plan.iter_building_tiles())


def _xyz_copy(city, folder, nonfinite_every=0):
    """The demo city's LAZ files as XYZ text (x y z class), optionally a NaN row every N rows."""
    import laspy

    out = []
    for p in city.laz_paths:
        las = laspy.read(p)
        rows = np.column_stack([las.x, las.y, las.z, np.asarray(las.classification)])
        if nonfinite_every:
            rows[::nonfinite_every, 2] = np.nan
        q = folder / (p.stem + ".xyz")
        np.savetxt(q, rows, fmt=["%.3f", "%.3f", "%.3f", "%d"])
        out.append(q)
    return out


def test_text_files_with_dropped_points_in_groups(city, tmp_path):
    """Text files are read again by streaming them; chunks that lost non-finite points are read
    again whole."""
    xyz = _xyz_copy(city, tmp_path, nonfinite_every=40_003)
    opts = dict(layer=city.footprints_layer, tile_size_m=50.0, points_crs=RD, chunk_size=50_000)
    whole, grouped = _grouped_vs_whole(xyz, city.footprints_path, group_points=1, **opts)
    assert any(f.n_nonfinite_dropped for f in whole[1].files)


def test_mixed_classified_and_unclassified_files_in_groups(city, tmp_path):
    """Points of the unclassified file get class 0 in a classified stream, also in a group that
    reads only that file."""
    import laspy

    las = laspy.read(city.laz_paths[1])
    xyz = tmp_path / "east.xyz"
    np.savetxt(xyz, np.column_stack([las.x, las.y, las.z]), fmt="%.3f")
    opts = dict(layer=city.footprints_layer, tile_size_m=50.0, points_crs=RD, classes=(6, 1, 0))
    whole, grouped = _grouped_vs_whole([city.laz_paths[0], xyz], city.footprints_path, group_points=1, **opts)
    east = [t for t in whole[0] if t.stats.n_files == 1 and t.footprint.polygon.bounds[0] > city.tile_split_x]
    assert east and all(t.classification is not None and (t.classification == 0).all() for t in east)


def test_read_ranges_hands_out_the_points_of_iter_chunks(city, tmp_path):
    """Every reader: the points of the ranges asked for, in file order, as ``iter_chunks`` gives them."""
    import open3d as o3d

    las_src = open_point_source(city.laz_paths[0])
    ref = np.concatenate([np.column_stack([c.x, c.y, c.z]) for c in las_src.iter_chunks(1_000_000, None)])
    pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(ref))
    ply = tmp_path / "p.ply"
    o3d.t.io.write_point_cloud(str(ply), pcd)
    txt = tmp_path / "p.xyz"
    np.savetxt(txt, ref, fmt="%.3f")
    ranges = [(0, 10), (10, 5_000), (41_000, 95_123), (120_000, len(ref))]
    want = np.concatenate([ref[a:b] for a, b in ranges])
    for path in (city.laz_paths[0], ply, txt):
        src = open_point_source(path)
        chunks = list(src.read_ranges(ranges, 30_000, None))
        assert all(len(c) <= 30_000 for c in chunks)
        got = np.concatenate([np.column_stack([c.x, c.y, c.z]) for c in chunks])
        np.testing.assert_allclose(got, want, atol=6e-4 if path == txt else 0)
        assert list(src.read_ranges([], 30_000, None)) == []


def test_assigner_counts_the_points_it_holds():
    fps = [Footprint("a", shapely.box(0, 0, 10, 10), None, 0), Footprint("b", shapely.box(10, 0, 20, 10), None, 1)]
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-5, 25, 20_000), rng.uniform(-5, 15, 20_000)
    for method in ("raster", "exact"):
        for n_collect in (2, 1):
            a = PointAssigner(fps, 1.0, 3.0, method, n_collect=n_collect)
            for s in range(0, len(x), 7_000):
                a.add(PointChunk(x[s:s + 7_000], y[s:s + 7_000], np.zeros(len(x[s:s + 7_000])), None, None, "t"))
            got = [a.take(i) for i in range(n_collect)]
            assert a.peak_held == sum(len(p.xyz) + len(p.ring_z) for p in got) > 0
            assert a.n_held == 0
            if n_collect == 1:  # b gathers nothing, but keeps its points out of a's band
                assert not shapely.contains_xy(fps[1].polygon, got[0].xyz[:, 0], got[0].xyz[:, 1]).any()
                assert len(a.search_bounds) == 1


def test_group_points_is_checked():
    with pytest.raises(TilingConfigError, match="group_points"):
        TilingOptions(group_points=-1)
    assert TilingOptions().group_points > 0


@needs_shared("delft")
def test_delft_in_groups_equals_one_pass():
    whole, grouped = _grouped_vs_whole(DELFT_LAZ, DELFT_FP, group_points=40_000, points_crs=RD)
    assert whole[1].counts() == {"ok": 160} and len(grouped[2].groups) >= 4
    assert grouped[2].peak_points_held < 0.5 * whole[2].peak_points_held
