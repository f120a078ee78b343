"""Point readers: LAS/LAZ chunking and CRS, PLY/PCD/XYZ, bad files."""

import laspy
import numpy as np
import pytest

from arcpro_geo.tiling import NonFiniteCoordinatesError, PointFileError, TilingConfigError, TilingOptions
from arcpro_geo.tiling.points import open_point_source
from arcpro_geo.tiling.synthetic import make_scene, write_scene_laz

from needs import needs_shared, shared_path

DELFT = shared_path("delft")
needs_delft = needs_shared("delft")


def _concat(chunks):
    return np.concatenate([np.column_stack([c.x, c.y, c.z]) for c in chunks])


@needs_delft
def test_delft_laz_has_no_crs_and_chunks_reassemble_the_file():
    src = open_point_source(DELFT / "ahn3_cropped_2.laz")
    assert src.info.crs is None and src.info.count == 208432 and src.info.format == "LAS 1.2"
    chunks = list(src.iter_chunks(50_000, "EPSG:28992"))
    assert [c.offset for c in chunks] == [0, 50_000, 100_000, 150_000, 200_000]
    whole = laspy.read(DELFT / "ahn3_cropped_2.laz")
    np.testing.assert_array_equal(_concat(chunks), np.column_stack([whole.x, whole.y, whole.z]))
    np.testing.assert_array_equal(np.concatenate([c.classification for c in chunks]), whole.classification)
    assert all(c.crs == "EPSG:28992" and c.source.endswith("ahn3_cropped_2.laz") for c in chunks)


def test_written_laz_carries_its_crs(tmp_path):
    path = write_scene_laz(make_scene(2), tmp_path / "s.laz", 5_000)
    src = open_point_source(path)
    assert src.info.crs is not None and src.info.crs.to_epsg() == 28992
    assert sum(len(c) for c in src.iter_chunks(999, None)) == 5_000


def test_missing_and_unsupported_files(tmp_path):
    with pytest.raises(PointFileError, match="not found: .*nope.laz"):
        open_point_source(tmp_path / "nope.laz")
    (tmp_path / "a.e57").write_bytes(b"x")
    with pytest.raises(PointFileError, match="unsupported point format '.e57'"):
        open_point_source(tmp_path / "a.e57")


@needs_delft
def test_truncated_laz_fails_with_file_and_position(tmp_path):
    data = (DELFT / "ahn3_cropped_2.laz").read_bytes()
    bad = tmp_path / "truncated.laz"
    bad.write_bytes(data[: len(data) // 2])
    src = open_point_source(bad)  # the header is intact
    with pytest.raises(PointFileError, match=r"truncated.laz: corrupt or truncated point data after \d+ of 208432"):
        for _ in src.iter_chunks(20_000, None):
            pass
    stub = tmp_path / "stub.laz"
    stub.write_bytes(data[:100])
    with pytest.raises(PointFileError, match="stub.laz: not a readable LAS/LAZ file"):
        open_point_source(stub)


def test_xyz_text_with_nan_is_dropped_and_counted_or_refused(tmp_path):
    p = tmp_path / "c.xyz"
    p.write_text("# x y z class\n1 2 3 6\n4 5 nan 6\n7,8,9,2\n".replace(",", " ") + "10 11 12 6\n")
    src = open_point_source(p)
    assert src.info.count == 4 and src.info.bounds == (1.0, 2.0, 10.0, 11.0)
    (chunk,) = list(src.iter_chunks(100, None))
    assert len(chunk) == 3 and chunk.n_nonfinite_dropped == 1
    np.testing.assert_array_equal(chunk.classification, [6, 2, 6])
    with pytest.raises(NonFiniteCoordinatesError, match=r"c.xyz: 1 point\(s\) with NaN/inf .*first at point 1"):
        list(open_point_source(p, nonfinite="error").iter_chunks(100, None))
    bad = tmp_path / "bad.xyz"
    bad.write_text("1 2 3\n1 2 x\n")
    with pytest.raises(PointFileError, match="bad.xyz: not a readable XYZ"):
        open_point_source(bad)


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_open3d_formats_keep_float64_and_classes(tmp_path, suffix):
    import open3d as o3d

    xyz = np.array([[85000.123456, 447000.654321, 1.5], [85001.0, 447001.0, np.inf], [85002.0, 447002.0, 2.5]])
    pc = o3d.t.geometry.PointCloud()
    pc.point.positions = o3d.core.Tensor(xyz)
    pc.point.classification = o3d.core.Tensor(np.array([[2], [6], [6]], np.uint8))
    path = tmp_path / f"c{suffix}"
    o3d.t.io.write_point_cloud(str(path), pc)
    (chunk,) = list(open_point_source(path).iter_chunks(10, None))
    assert chunk.n_nonfinite_dropped == 1
    np.testing.assert_array_equal(chunk.x, [85000.123456, 85002.0])
    np.testing.assert_array_equal(chunk.classification, [2, 6])


def test_corrupt_ply_is_an_error(tmp_path):
    p = tmp_path / "junk.ply"
    p.write_text("not a ply file")
    with pytest.raises(PointFileError, match="junk.ply: open3d could not read"):
        open_point_source(p)


def test_options_are_validated_before_any_data():
    with pytest.raises(TilingConfigError, match="points_crs: cannot understand CRS 'EPSG:99999999'"):
        TilingOptions(points_crs="EPSG:99999999")
    with pytest.raises(TilingConfigError, match="buffer_m"):
        TilingOptions(buffer_m=-1)
    with pytest.raises(TilingConfigError, match="classes"):
        TilingOptions(classes=("6",))
    with pytest.raises(TilingConfigError, match="unknown option"):
        TilingOptions().replace(bufer_m=1.0)
    assert TilingOptions(points_crs="28992").replace(buffer_m=0.5).buffer_m == 0.5


def test_colours_are_read_from_las_and_ply(tmp_path):
    """RGB reaches the chunks (the vegetation cue of photogrammetric clouds): LAS 16-bit colour
    and PLY colours, as the files hold them; a LAS format without colour gives none."""
    import open3d as o3d

    xyz = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 2.0], [0.0, 1.0, 3.0]])
    rgb = np.array([[65535, 0, 0], [0, 65535, 0], [1000, 2000, 3000]], dtype=np.uint16)
    for fmt, coloured in ((7, True), (6, False)):
        las = laspy.LasData(laspy.LasHeader(point_format=fmt, version="1.4"))
        las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        if coloured:
            las.red, las.green, las.blue = rgb[:, 0], rgb[:, 1], rgb[:, 2]
        las.write(tmp_path / f"c{fmt}.las")
        chunk = next(open_point_source(str(tmp_path / f"c{fmt}.las")).iter_chunks(10, None))
        if coloured:
            assert np.array_equal(chunk.rgb, rgb)
        else:
            assert chunk.rgb is None
    pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(xyz, o3d.core.float64))
    pcd.point.colors = o3d.core.Tensor(rgb.astype(np.float32) / 65535, o3d.core.float32)
    o3d.t.io.write_point_cloud(str(tmp_path / "c.ply"), pcd)
    chunk = next(open_point_source(str(tmp_path / "c.ply")).iter_chunks(10, None))
    assert chunk.rgb is not None and np.allclose(chunk.rgb / chunk.rgb.max(), rgb / rgb.max(), atol=0.01)
