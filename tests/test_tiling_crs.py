"""CRSs: compound CRSs (RD + NAP, Lambert-93 + IGN69), heights in feet, clouds in different CRSs in
one run, and CRSs that are refused (degrees, feet for x/y), with fixtures written here."""

import dataclasses

import numpy as np
import pyproj
import pytest

from arcpro_geo.tiling import (CRSUnitError, GeographicCRSError, TilingConfigError, TilingOptions,
                               tile_buildings)
from arcpro_geo.tiling.synthetic import make_scene, scene_points, write_scene_footprints, write_scene_laz

laspy = pytest.importorskip("laspy")

FT = 0.3048006096012192  # US survey foot in metres


def _write(path, x, y, z, cls, crs):
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([np.floor(x.min()), np.floor(y.min()), 0.0])
    header.add_crs(pyproj.CRS(crs))
    las = laspy.LasData(header)
    las.x, las.y, las.z = x, y, z
    las.classification = cls
    las.write(path)
    return path


@pytest.fixture(scope="module")
def rd(tmp_path_factory):
    d = tmp_path_factory.mktemp("crs")
    scene = make_scene(3, seed=4)
    laz = write_scene_laz(scene, d / "rd.laz", 90_000, seed=4)
    fp = write_scene_footprints(scene, d / "rd.gpkg")
    ref, _ = tile_buildings([laz], fp)
    return scene, d, laz, fp, {t.id: t for t in ref}


def test_compound_rd_nap_reads_like_rd(rd):
    scene, d, _, fp, ref = rd
    laz = write_scene_laz(dataclasses.replace(scene, crs="EPSG:7415"), d / "rdnap.laz", 90_000, seed=4)
    tiles, summary = tile_buildings([laz], fp)  # footprints in EPSG:28992, the horizontal part: no reprojection
    assert summary.crs == "EPSG:7415"
    assert {t.id: t.n_points for t in tiles} == {i: t.n_points for i, t in ref.items()}
    assert all("reprojected" not in " ".join(t.footprint.repairs) for t in tiles)
    assert all(t.ground_z == ref[t.id].ground_z for t in tiles)


def test_lambert93_ign69_with_wgs84_footprints(tmp_path):
    scene = make_scene(3, seed=6, origin_xy=(652_000.0, 6_862_000.0), crs="EPSG:5698")  # Paris
    laz = write_scene_laz(scene, tmp_path / "l93.laz", 90_000, seed=6)
    fp = write_scene_footprints(dataclasses.replace(scene, crs="EPSG:2154"), tmp_path / "wgs.geojson",
                                crs="EPSG:4326")
    tiles, summary = tile_buildings([laz], fp)
    assert summary.crs == "EPSG:5698" and summary.counts() == {"ok": 9}
    for t in tiles:
        b = next(b for b in scene.buildings if b.id == t.id)
        assert "reprojected EPSG:4326 -> EPSG:5698" in t.footprint.repairs
        assert t.footprint.polygon.centroid.distance(
            __import__("shapely").box(b.x0, b.y0, b.x1, b.y1).centroid) < 0.05
        assert np.median(t.xyz_local[:, 2]) == pytest.approx(b.height_m, abs=0.15)


def test_heights_in_us_feet_are_converted_to_metres(tmp_path):
    """UTM 18N + NAVD88 height (ftUS): z in feet in the file, metres in the tiles; the run's CRS is
    the horizontal one, so nothing downstream reads feet as metres."""
    scene = make_scene(2, seed=7, origin_xy=(583_000.0, 4_507_000.0), crs="EPSG:32618")
    x, y, z, cls = next(scene_points(scene, 40_000, seed=7))
    laz = _write(tmp_path / "ft.laz", x, y, z / FT, cls, "EPSG:32618+6360")
    fp = write_scene_footprints(scene, tmp_path / "fp.gpkg")
    tiles, summary = tile_buildings([laz], fp)
    assert summary.crs == "EPSG:32618"
    assert "z converted from US survey foot to metres" in summary.files[0].conversion
    for t in tiles:
        b = next(b for b in scene.buildings if b.id == t.id)
        assert np.median(t.xyz_local[:, 2]) == pytest.approx(b.height_m, abs=0.15)
        assert t.ground_z == pytest.approx(float(scene.ground_z((b.x0 + b.x1) / 2, 0)), abs=0.15)


def test_clouds_in_different_crss_in_one_run(rd, tmp_path):
    """Half the scene in RD, half in UTM 31N (ETRS89): the second file is reprojected to the
    first's CRS and every building gets the points it gets from one RD file."""
    scene, d, laz, fp, ref = rd
    las = laspy.read(laz)
    x, y, z, cls = np.asarray(las.x), np.asarray(las.y), np.asarray(las.z), np.asarray(las.classification)
    west = x < scene.origin_xy[0] + scene.size_m / 2
    a = _write(tmp_path / "west_rd.laz", x[west], y[west], z[west], cls[west], "EPSG:28992")
    tr = pyproj.Transformer.from_crs("EPSG:28992", "EPSG:25831", always_xy=True)
    ux, uy = tr.transform(x[~west], y[~west])
    b = _write(tmp_path / "east_utm.laz", ux, uy, z[~west], cls[~west], "EPSG:25831")
    tiles, summary = tile_buildings([a, b], fp)
    assert summary.crs == "EPSG:28992"
    assert summary.files[1].conversion == "x/y reprojected EPSG:25831 -> EPSG:28992"
    assert summary.files[0].conversion is None
    got = {t.id: t for t in tiles}
    assert set(got) == set(ref)
    for i, t in got.items():  # millimetre rounding of the UTM file moves only boundary points
        assert abs(t.n_points - ref[i].n_points) <= 3
        np.testing.assert_allclose(np.sort(t.xyz_world()[:, 2]).mean(), np.sort(ref[i].xyz_world()[:, 2]).mean(),
                                   atol=0.01)


def test_refused_crss_name_the_file_and_the_unit(rd, tmp_path):
    scene, d, laz, fp, _ = rd
    las = laspy.read(laz)
    x, y, z, cls = np.asarray(las.x), np.asarray(las.y), np.asarray(las.z), np.asarray(las.classification)
    lon, lat = pyproj.Transformer.from_crs("EPSG:28992", "EPSG:4326", always_xy=True).transform(x, y)
    geo = _write(tmp_path / "degrees.laz", lon, lat, z, cls, "EPSG:4326")
    with pytest.raises(GeographicCRSError, match=r"degrees\.laz: the points are in a geographic CRS \(EPSG:4326"):
        tile_buildings([geo], fp)
    feet = _write(tmp_path / "feet.laz", x / FT, y / FT, z, cls, "EPSG:2263")
    with pytest.raises(CRSUnitError, match=r"feet\.laz: the points' CRS EPSG:2263 has x/y in US survey foot"):
        tile_buildings([feet], fp)
    with pytest.raises(TilingConfigError, match=r"points_crs \(--points-crs\): EPSG:2263 has x/y in US survey foot"):
        tile_buildings([laz], fp, TilingOptions(points_crs="EPSG:2263"))
