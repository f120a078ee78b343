"""Footprint reading: formats, ids, repairs, MultiPolygons, rejection, reprojection, bad files."""
import json

import geopandas
import pyproj
import pytest
import shapely

from arcpro_geo.tiling import FootprintFileError, TilingConfigError, read_footprints

from needs import needs_shared, shared_path

DELFT_FP = shared_path("delft/bgt_pand.sqlite")
needs_data = needs_shared("delft/bgt_pand.sqlite")


def _geojson(path, features, crs="EPSG:28992"):
    doc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": props, "geometry": geom} for props, geom in features]}
    if crs:
        doc["crs"] = {"type": "name", "properties": {"name": f"urn:ogc:def:crs:{crs.replace(':', '::')}"}}
    path.write_text(json.dumps(doc))
    return path


def _square(x, y, s):
    return [[[x, y], [x + s, y], [x + s, y + s], [x, y + s], [x, y]]]


@needs_data
def test_delft_footprints_and_ids():
    fs = read_footprints(DELFT_FP)
    assert len(fs.footprints) == 160 and not fs.rejected
    assert fs.id_field == "gml_id" and fs.crs == "EPSG:28992" and fs.layer is None
    f = fs.footprints[0]
    assert f.id == "b31e1feb1-00ba-11e6-b420-2bdcc4ab5d7f" and f.index == 0
    assert f.polygon.is_valid and f.polygon.exterior.is_ccw and f.attributes["identificatiebagpnd"] == 503100000018603
    by_bag = read_footprints(DELFT_FP, id_field="identificatiebagpnd")
    assert by_bag.footprints[0].id == "503100000018603"


def test_repairs_multipolygons_and_rejections(tmp_path):
    bowtie = {"type": "Polygon", "coordinates": [[[0, 0], [10, 10], [10, 0], [0, 10], [0, 0]]]}
    multi = {"type": "MultiPolygon", "coordinates": [_square(100, 0, 10), _square(120, 0, 3)]}
    feats = [({"name": "ok"}, {"type": "Polygon", "coordinates": _square(50, 0, 10)}),
             ({"name": "bowtie"}, bowtie),
             ({"name": "multi"}, multi),
             ({"name": "point"}, {"type": "Point", "coordinates": [1, 1]}),
             ({"name": "tiny"}, {"type": "Polygon", "coordinates": _square(200, 0, 0.5)}),
             ({"name": "null"}, None)]
    path = _geojson(tmp_path / "f.geojson", feats)
    fs = read_footprints(path, id_field="name")
    ids = [f.id for f in fs.footprints]
    assert ids == ["ok", "bowtie", "multi"]
    bow = fs.footprints[1]
    assert bow.polygon.is_valid and bow.repairs[0].startswith("make_valid: Self-intersection")
    assert "kept the largest of 2 parts" in bow.repairs[1] and bow.area_m2 == pytest.approx(25.0)
    m = fs.footprints[2]
    assert m.area_m2 == pytest.approx(100.0) and "dropped 9.00 m2" in m.repairs[0]
    assert {(r.id, r.reason) for r in fs.rejected} == {("point", "not_polygonal"), ("tiny", "too_small"),
                                                         ("null", "empty_geometry")}
    split = read_footprints(path, id_field="name", multipolygon="split")
    assert [f.id for f in split.footprints if f.id.startswith("multi")] == ["multi#1", "multi#2"]
    assert all(f.index == 2 for f in split.footprints if f.id.startswith("multi"))


def test_parts_along_each_other_are_merged_before_the_multipolygon_policy(tmp_path):
    """One building's pieces that a union left apart (a 1 cm gap, or touching along a party wall)
    are one footprint with nothing of either lost; parts a metre apart, or meeting at a corner
    only, still follow the multipolygon policy."""
    wing = [[[110.01, 0], [120, 0], [120, 6], [110.01, 6], [110.01, 0]]]  # 1 cm from the first part
    along = {"type": "MultiPolygon", "coordinates": [_square(100, 0, 10), wing]}
    touching = {"type": "MultiPolygon", "coordinates": [_square(300, 0, 10), _square(310, 0, 4)]}
    apart = {"type": "MultiPolygon", "coordinates": [_square(200, 0, 10), _square(211, 0, 3)]}
    corner = {"type": "MultiPolygon", "coordinates": [_square(400, 0, 10), _square(410, 10, 4)]}
    path = _geojson(tmp_path / "m.geojson", [({"name": n}, g) for n, g in
                                             (("along", along), ("touching", touching), ("apart", apart),
                                              ("corner", corner))])
    fs = {f.id: f for f in read_footprints(path, id_field="name").footprints}
    a = fs["along"]
    assert a.polygon.geom_type == "Polygon" and a.polygon.is_valid and a.polygon.exterior.is_ccw
    assert a.polygon.contains(shapely.union_all([shapely.Polygon(_square(100, 0, 10)[0]), shapely.Polygon(wing[0])]))
    assert a.area_m2 == pytest.approx(100.0 + 9.99 * 6 + 0.01 * 6, abs=1e-6)  # the gap, and nothing else, filled
    assert "2 parts within 0.05 m of each other merged into 1" in a.repairs[0]
    assert fs["touching"].area_m2 == pytest.approx(116.0) and fs["touching"].polygon.geom_type == "Polygon"
    for name, kept, dropped in (("apart", 100.0, "9.00"), ("corner", 100.0, "16.00")):
        f = fs[name]
        assert f.area_m2 == pytest.approx(kept) and f"dropped {dropped} m2" in f.repairs[-1], (name, f.repairs)
    off = {f.id: f for f in read_footprints(path, id_field="name", merge_m=0.0).footprints}
    assert off["along"].area_m2 == pytest.approx(100.0) and "kept the largest of 2 parts" in off["along"].repairs[0]
    split = read_footprints(path, id_field="name", multipolygon="split")
    assert [f.id for f in split.footprints if f.id.startswith("along")] == ["along"]


def test_holes_are_kept(tmp_path):
    ring = {"type": "Polygon", "coordinates": [_square(0, 0, 30)[0], [[10, 10], [10, 20], [20, 20], [20, 10], [10, 10]]]}
    fs = read_footprints(_geojson(tmp_path / "h.geojson", [({}, ring)]))
    assert len(fs.footprints[0].polygon.interiors) == 1 and fs.footprints[0].area_m2 == pytest.approx(800.0)
    assert fs.id_field is None and fs.footprints[0].id == "0"


def test_id_field_problems(tmp_path):
    path = _geojson(tmp_path / "d.geojson", [({"k": "a"}, {"type": "Polygon", "coordinates": _square(0, 0, 5)}),
                                             ({"k": "a"}, {"type": "Polygon", "coordinates": _square(9, 0, 5)})])
    with pytest.raises(FootprintFileError, match="id field 'k' is not unique"):
        read_footprints(path, id_field="k")
    with pytest.raises(TilingConfigError, match="has no field 'nope'; fields: k"):
        read_footprints(path, id_field="nope")
    assert [f.id for f in read_footprints(path).footprints] == ["0", "1"]  # auto skips non-unique fields


def test_empty_missing_and_garbage_files(tmp_path):
    with pytest.raises(FootprintFileError, match="has no features"):
        read_footprints(_geojson(tmp_path / "e.geojson", []))
    with pytest.raises(FootprintFileError, match="not found"):
        read_footprints(tmp_path / "missing.gpkg")
    (tmp_path / "g.gpkg").write_bytes(b"garbage")
    with pytest.raises(FootprintFileError, match="g.gpkg: not a readable footprint file"):
        read_footprints(tmp_path / "g.gpkg")


def test_formats_agree_and_reprojection(tmp_path):
    polys = [shapely.box(85000 + 20 * i, 447000, 85010 + 20 * i, 447012) for i in range(3)]
    gdf = geopandas.GeoDataFrame({"id": ["a", "b", "c"]}, geometry=polys, crs="EPSG:28992")
    paths = [tmp_path / "f.gpkg", tmp_path / "f.shp", tmp_path / "f.geojson", tmp_path / "f.parquet",
             tmp_path / "f.sqlite"]
    for p in paths:
        gdf.to_parquet(p) if p.suffix == ".parquet" else gdf.to_file(p)
    for p in paths:
        fs = read_footprints(p)
        assert [f.id for f in fs.footprints] == ["a", "b", "c"], p
        assert all(f.polygon.equals_exact(q, 1e-6) for f, q in zip(fs.footprints, polys)), p
    gdf.to_crs("EPSG:4326").to_file(tmp_path / "wgs.geojson")
    fs = read_footprints(tmp_path / "wgs.geojson", target_crs=pyproj.CRS("EPSG:28992"))
    assert fs.source_crs == "EPSG:4326" and fs.crs == "EPSG:28992"
    # GeoJSON stores degrees with 7 decimals (about 1 cm)
    assert all(f.polygon.equals_exact(q, 0.02) for f, q in zip(fs.footprints, polys))
    assert "reprojected EPSG:4326 -> EPSG:28992" in fs.footprints[0].repairs


def test_layer_choice(tmp_path):
    p = tmp_path / "two.gpkg"
    g = geopandas.GeoDataFrame({"id": ["x"]}, geometry=[shapely.box(0, 0, 5, 5)], crs="EPSG:28992")
    g.to_file(p, layer="a")
    g.to_file(p, layer="b")
    with pytest.raises(FootprintFileError, match="several layers .*--footprint-layer"):
        read_footprints(p)
    assert read_footprints(p, layer="b").layer == "b"
    with pytest.raises(TilingConfigError, match="no layer 'c'"):
        read_footprints(p, layer="c")
