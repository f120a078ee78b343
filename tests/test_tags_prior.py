"""Buildings the cloud does not show, modelled from their OpenStreetMap tags (processing/tags.py):
the tag reading on its own, and through ``arcpro run`` on an .osm.pbf with empty lots."""

import json
import math
import subprocess
import sys

import numpy as np
import pyproj
import pytest
import shapely

from arcpro_geo.compiler import compile_program
from arcpro_geo.processing.tags import DEFAULT_PITCH_DEG, LEVEL_M, MIN_EAVE_M, tags_program
from arcpro_geo.tiling.osm import _bearing
from arcpro_geo.tiling.synthetic import make_scene, write_scene_laz
from validators import invalid_features, run_val3dity

BOX = shapely.box(-6, -4, 6, 4)  # 12 m along x, 8 m along y


def _top(program) -> float:
    return float(compile_program(program, "t").vertices[:, 2].max())


def test_height_and_roof_height_put_the_ridge_at_the_height():
    p, how = tags_program(BOX, {"osm_height_m": 12.0, "osm_roof_shape": "gabled", "osm_roof_height_m": 3.0})
    (layer,) = p.layers
    assert layer.h == pytest.approx(9.0) and layer.roof.type == "gable" and layer.roof.rise == pytest.approx(3.0)
    c = np.asarray(layer.contour)
    d = c[(layer.roof.edge + 1) % 4] - c[layer.roof.edge]
    assert abs(d[0]) == pytest.approx(12.0)  # the ridge runs along the longest side
    assert _top(p) == pytest.approx(12.0)
    assert how == "height 12 m, gable roof 3.00 m high (roof:height)"


def test_orientation_across_turns_the_ridge():
    p, _ = tags_program(BOX, {"osm_height_m": 12.0, "osm_roof_shape": "gabled", "osm_roof_orientation": "across"})
    c = np.asarray(p.layers[0].contour)
    d = c[(p.layers[0].roof.edge + 1) % 4] - c[p.layers[0].roof.edge]
    assert abs(d[1]) == pytest.approx(8.0)
    # half the 12 m across the ridge at the default pitch
    assert p.layers[0].roof.rise == pytest.approx(6.0 * math.tan(math.radians(DEFAULT_PITCH_DEG)))


def test_levels_add_the_roof_and_the_angle_sets_it():
    p, how = tags_program(BOX, {"osm_levels": 3.0, "osm_roof_shape": "hipped", "osm_roof_angle_deg": 45.0})
    (layer,) = p.layers
    assert layer.roof.type == "hip" and layer.h == pytest.approx(3 * LEVEL_M)
    assert layer.roof.rise == pytest.approx(4.0)  # the inradius of the 12 x 8 rectangle at 45 degrees
    assert "3 levels x 3 m" in how and "roof:angle 45 deg" in how
    p, _ = tags_program(BOX, {"osm_levels": 2.0, "osm_roof_shape": "gabled", "osm_roof_levels": 1.0})
    assert (p.layers[0].h, p.layers[0].roof.rise) == (pytest.approx(6.0), pytest.approx(3.0))


@pytest.mark.parametrize("direction,low", [("S", (0.0, -4.0)), ("N", (0.0, 4.0)), ("E", (6.0, 0.0)), ("270", (-6.0, 0.0))])
def test_a_shed_slopes_down_towards_roof_direction(direction, low):
    p, _ = tags_program(BOX, {"osm_height_m": 8.0, "osm_roof_shape": "skillion", "osm_roof_height_m": 2.0,
                              "osm_roof_direction_deg": _bearing(direction)})
    c = np.asarray(p.layers[0].contour)
    k = p.layers[0].roof.edge
    mid = (c[k] + c[(k + 1) % 4]) / 2
    assert tuple(mid) == pytest.approx(low)  # the low eave lies on the edge facing that way
    m = compile_program(p, "shed")
    roof_low = m.vertices[np.isclose(m.vertices[:, 2], 6.0)][:, :2]
    assert len(roof_low) and np.allclose(np.abs((roof_low - low) @ np.sign(low)), 0.0)


def test_what_cannot_be_said_is_said():
    assert tags_program(BOX, {"osm_roof_shape": "gabled"}) == (None, "its tags give no height (height or building:levels)")
    p, how = tags_program(BOX, {"osm_height_m": 2.0, "osm_roof_shape": "gabled"})
    assert p.layers[0].h == pytest.approx(MIN_EAVE_M) and "roof lowered" in how
    p, how = tags_program(BOX, {"osm_height_m": 20.0, "osm_roof_shape": "zigzag"})
    assert p.layers[0].roof is None and p.layers[0].h == 20.0 and "roof:shape=zigzag has no primitive" in how
    ell = shapely.Polygon([(0, 0), (10, 0), (10, 4), (4, 4), (4, 10), (0, 10)])
    p, how = tags_program(ell, {"osm_height_m": 9.0, "osm_roof_shape": "hipped"})
    assert p.layers[0].roof.type == "gable" and "non-convex outline: gable" in how
    p, how = tags_program(BOX, {"osm_height_m": 6.0, "osm_min_height_m": 3.0})
    assert p.layers[0].h == 6.0 and "min_height 3 m not modelled" in how
    assert tags_program(BOX, {"osm_height_m": 0.5})[0] is None


def _osm_with_empty_lots(scene, path):
    """b0's outline (it has points) and four footprints on empty street corners, tagged or not."""
    import osmium
    from osmium.osm.mutable import Node, Way

    to_ll = pyproj.Transformer.from_crs("EPSG:28992", "EPSG:4326", always_xy=True)
    nodes, ways = [], []

    def way(x0, y0, x1, y1, tags):
        ids = []
        for x, y in [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]:
            nodes.append(Node(id=len(nodes) + 1, location=to_ll.transform(x, y), version=1))
            ids.append(len(nodes))
        ways.append(Way(id=500 + len(ways), nodes=ids + ids[:1], tags=tags, version=1))
        return f"w{ways[-1].id}"

    b = scene.buildings[0]
    ox, oy = scene.origin_xy
    ids = {"points": way(b.x0, b.y0, b.x1, b.y1, {"building": "yes", "height": "40"}),
           "gable": way(ox + 27, oy + 27, ox + 33, oy + 31, {"building": "house", "height": "10", "roof:shape": "gabled",
                                                              "roof:height": "3"}),
           "levels": way(ox + 57, oy + 27, ox + 63, oy + 33, {"building": "yes", "building:levels": "2"}),
           "shape_only": way(ox + 27, oy + 57, ox + 33, oy + 63, {"building": "yes", "roof:shape": "hipped"}),
           "bare": way(ox + 57, oy + 57, ox + 63, oy + 63, {"building": "yes"})}
    with osmium.SimpleWriter(str(path)) as w:
        for n in nodes:
            w.add_node(n)
        for wy in ways:
            w.add_way(wy)
    return ids


@pytest.fixture(scope="module")
def lots(tmp_path_factory):
    d = tmp_path_factory.mktemp("tags")
    scene = make_scene(3, seed=3)
    laz = write_scene_laz(scene, d / "s.laz", 60_000, seed=3)
    return scene, laz, d / "lots.osm.pbf", _osm_with_empty_lots(scene, d / "lots.osm.pbf")


def _run(laz, osm, out, *extra):
    proc = subprocess.run([sys.executable, "-m", "arcpro_geo.processing.cli", "run", "--points", str(laz),
                           "--footprints", str(osm), "--out", str(out), "--formats", "cityjson", "--quiet", *extra],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return {json.loads(l)["id"]: json.loads(l) for l in (out / "programs.jsonl").read_text().splitlines()}


def test_run_models_empty_lots_from_their_tags(lots, tmp_path, val3dity):
    scene, laz, osm, ids = lots
    rows = _run(laz, osm, tmp_path / "run")
    assert rows[ids["points"]]["source"] != "osm_tags"  # the points win over the tags (40 m is wrong)
    assert rows[ids["points"]]["verdict"] == "ok"
    g = rows[ids["gable"]]
    assert (g["verdict"], g["reason"], g["source"]) == ("degraded", "no_points", "osm_tags")
    assert "modelled from its OSM tags: height 10 m, gable roof 3.00 m high (roof:height)" in g["message"]
    ground = float(scene.ground_z(scene.origin_xy[0] + 30, 0))
    assert g["program"]["ground_z"] == pytest.approx(ground, abs=0.1)  # the ground points around the lot
    (layer,) = g["program"]["layers"]
    assert layer["h"] == pytest.approx(7.0) and layer["roof"]["type"] == "gable"
    lv = rows[ids["levels"]]
    assert lv["source"] == "osm_tags" and lv["program"]["layers"][0]["h"] == pytest.approx(2 * LEVEL_M)
    for k in ("shape_only", "bare"):
        assert (rows[k := ids[k]]["verdict"], rows[k]["reason"]) == ("skipped", "no_points")
    assert "not modelled from its OSM tags: they give no height" in rows[ids["shape_only"]]["message"]
    assert "OSM tags" not in rows[ids["bare"]]["message"]  # no 3D tag at all: nothing to say
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["sources"]["osm_tags"] == 2
    city = json.loads((tmp_path / "run" / "city.city.json").read_text())
    obj = city["CityObjects"][ids["gable"]]
    assert obj["attributes"]["source"] == "osm_tags" and obj["attributes"]["osm_roof_shape"] == "gabled"
    scale, translate = city["transform"]["scale"][2], city["transform"]["translate"][2]
    objs = [obj] + [city["CityObjects"][c] for c in obj.get("children", [])]  # parts hold the geometry
    verts = {i for o in objs for geom in o.get("geometry", []) for shell in geom["boundaries"] for face in shell
             for ring in face for i in ring}
    z = [city["vertices"][i][2] * scale + translate for i in verts]
    assert max(z) - min(z) == pytest.approx(10.0, abs=0.01)
    assert not invalid_features(run_val3dity(val3dity, tmp_path / "run" / "city.city.json", tmp_path))


def test_no_footprint_tags_leaves_them_skipped(lots, tmp_path):
    scene, laz, osm, ids = lots
    rows = _run(laz, osm, tmp_path / "run", "--no-footprint-tags")
    assert rows[ids["gable"]]["verdict"] == "skipped" and rows[ids["gable"]]["source"] is None
