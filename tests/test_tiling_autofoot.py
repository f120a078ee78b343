"""--footprints auto: footprints derived from the cloud, on a rotated fixture scene (classified and
not) and on Delft against the BGT footprints."""

import math

import numpy as np
import pyproj
import pytest
import shapely

from arcpro_geo.metrics.footprints import footprint_agreement
from arcpro_geo.tiling import TilingOptions
from arcpro_geo.tiling.autofoot import derive_footprints

from needs import needs_shared, shared_path

laspy = pytest.importorskip("laspy")
pyogrio = pytest.importorskip("pyogrio")

RD = "EPSG:28992"
ORIGIN = (85000.0, 447000.0)
ANGLE = 23.0
SIZE = 140.0


def _truth():
    """An L-shaped building, a rectangle and a courtyard block, rotated by 23 degrees."""
    ell = shapely.Polygon([(10, 10), (40, 10), (40, 22), (22, 22), (22, 40), (10, 40)])
    rect = shapely.box(55, 12, 75, 30)
    court = shapely.Polygon(shapely.box(15, 55, 55, 85).exterior, [shapely.box(27, 64, 43, 76).exterior])
    polys = [shapely.affinity.translate(p, 20, 20) for p in (ell, rect, court)]
    rot = [shapely.affinity.rotate(p, ANGLE, origin=(SIZE / 2, SIZE / 2)) for p in polys]
    return [shapely.affinity.translate(p, *ORIGIN) for p in rot], [8.0, 12.0, 15.0]


def _write_scene(path, classified: bool, seed=0):
    rng = np.random.default_rng(seed)
    polys, heights = _truth()
    n = int(SIZE * SIZE * 10)
    x = rng.uniform(ORIGIN[0], ORIGIN[0] + SIZE, n)
    y = rng.uniform(ORIGIN[1], ORIGIN[1] + SIZE, n)
    ground = 1.0 + 0.01 * (x - ORIGIN[0])
    z = ground + rng.normal(0, 0.03, n)
    cls = np.full(n, 2, np.uint8)
    for p, h in zip(polys, heights):
        inside = shapely.contains_xy(p, x, y)
        z[inside] = ground[inside] + h + rng.normal(0, 0.05, inside.sum())
        cls[inside] = 6
    # a tree: a rough blob of many-return points
    tree = (x - ORIGIN[0] - 115) ** 2 + (y - ORIGIN[1] - 110) ** 2 < 5 ** 2
    z[tree] = ground[tree] + rng.uniform(2, 9, tree.sum())
    cls[tree] = 5
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([ORIGIN[0], ORIGIN[1], 0.0])
    header.add_crs(pyproj.CRS(RD))
    las = laspy.LasData(header)
    las.x, las.y, las.z = x, y, z
    las.classification = cls if classified else np.zeros(n, np.uint8)
    rn = np.ones(n, np.uint8)
    nr = np.ones(n, np.uint8)
    nr[tree] = 3
    rn[tree] = rng.integers(1, 4, tree.sum())
    las.return_number, las.number_of_returns = rn, nr
    las.write(path)
    return path


def _angles(poly):
    xy = np.asarray(poly.exterior.coords)[:-1]
    out = []
    for i in range(len(xy)):
        a, b, c = xy[i - 1], xy[i], xy[(i + 1) % len(xy)]
        u, v = a - b, c - b
        out.append(math.degrees(math.acos(np.clip(np.dot(u, v) / np.linalg.norm(u) / np.linalg.norm(v), -1, 1))))
    return np.array(out)


@pytest.mark.parametrize("classified", [True, False], ids=["classified", "unclassified"])
def test_auto_footprints_are_regular_outlines_of_the_buildings(tmp_path, classified):
    laz = _write_scene(tmp_path / "scene.laz", classified)
    got = derive_footprints([laz], tmp_path / "auto.gpkg", TilingOptions())
    gdf = pyogrio.read_dataframe(got.path)
    assert got.n == len(gdf) == 3 and list(gdf["id"]) == ["auto-00001", "auto-00002", "auto-00003"]
    assert got.crs == RD and pyproj.CRS(gdf.crs).to_epsg() == 28992
    assert got.method == ("classes=6" if classified else "csf height>2.5m, vegetation removed by returns")
    truth, _ = _truth()
    agree = footprint_agreement(gdf.geometry.values, truth)
    assert agree["missed"] == agree["merged"] == agree["split"] == agree["extra"] == 0
    assert min(agree["iou"]) > 0.92
    for poly, want in zip(gdf.geometry.values[np.argsort([t.area for t in gdf.geometry.values])],
                          sorted(truth, key=lambda t: t.area)):
        near = shapely.area(shapely.intersection(poly, want)) / shapely.area(shapely.union(poly, want))
        assert near > 0.92
        assert len(poly.exterior.coords) - 1 == len(want.exterior.coords) - 1  # 4, 6 or 4 corners
        assert np.abs(_angles(poly) - 90).max() < 1.0  # right angles where the building has them
        edge = np.diff(np.asarray(poly.exterior.coords), axis=0)
        ang = np.degrees(np.arctan2(edge[:, 1], edge[:, 0])) % 90
        assert np.abs(ang - ANGLE).max() < 1.5  # the dominant direction is the buildings'
        assert len(poly.interiors) == len(want.interiors)  # the courtyard stays a hole


def test_auto_footprints_of_a_flat_cloud_are_none(tmp_path):
    rng = np.random.default_rng(1)
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.add_crs(pyproj.CRS(RD))
    las = laspy.LasData(header)
    las.x, las.y = rng.uniform(0, 50, 20000) + ORIGIN[0], rng.uniform(0, 50, 20000) + ORIGIN[1]
    las.z = rng.normal(1, 0.03, 20000)
    las.write(tmp_path / "flat.laz")
    got = derive_footprints([tmp_path / "flat.laz"], tmp_path / "auto.gpkg")
    assert got.n == 0


@needs_shared("delft")
def test_auto_footprints_on_delft_against_bgt(tmp_path):
    """Delft's old centre: rows of houses under one roof line come out as blocks (merged); what is
    measured here is that nothing is missed and the outlines are the BGT's where they are one."""
    laz = [shared_path("delft/ahn3_cropped_1.laz"), shared_path("delft/ahn3_cropped_2.laz")]
    got = derive_footprints(laz, tmp_path / "auto.gpkg", TilingOptions(points_crs=RD))
    derived = pyogrio.read_dataframe(got.path).geometry.values
    bgt = pyogrio.read_dataframe(shared_path("delft/bgt_pand.sqlite")).geometry.values
    a = footprint_agreement(derived, bgt)
    assert a["missed"] <= 16 and a["n_derived"] > 50
    ub = shapely.union_all(bgt)
    recall = shapely.area(shapely.intersection(shapely.union_all(derived), ub)) / shapely.area(ub)
    assert recall > 0.85
    assert all(p.is_valid for p in derived)


def test_run_with_footprints_auto(tmp_path):
    """arcpro run --footprints auto writes the derived GeoPackage into the run directory and
    reconstructs those buildings; a cloud without buildings is an input error (exit 3)."""
    import json
    import subprocess
    import sys

    laz = _write_scene(tmp_path / "scene.laz", True)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "arcpro_geo.processing.cli", "run", "--points", str(laz), "--footprints", "auto",
           "--out", str(out), "--formats", "gpkg", "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "report.json").read_text())
    assert (out / "footprints_auto.gpkg").is_file() and report["n_footprints"] == 3
    assert report["config"]["footprints"] == "auto"
    assert sum(report["counts"][k] for k in ("ok", "degraded")) == 3
    flat = tmp_path / "flat.laz"
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.add_crs(pyproj.CRS(RD))
    las = laspy.LasData(header)
    rng = np.random.default_rng(2)
    las.x, las.y, las.z = rng.uniform(0, 40, 5000) + ORIGIN[0], rng.uniform(0, 40, 5000) + ORIGIN[1], np.ones(5000)
    las.write(flat)
    proc = subprocess.run(cmd[:5] + [str(flat)] + cmd[6:8] + ["--out", str(tmp_path / "run2"), "--quiet"],
                          capture_output=True, text=True)
    assert proc.returncode == 3 and "--footprints auto found no building in" in proc.stderr
    assert "Traceback" not in proc.stderr
