"""Buildings the cloud does not show, modelled from the buildings beside them
(processing/neighbours.py), through ``arcpro run``: a footprint too small for a sparse cloud to
have hit is extruded to its neighbours' height; one that should have held many points stays
skipped (not built, or not yet); the option turns it off."""
import json

import numpy as np
import pytest
import shapely

from arcpro_geo.processing.neighbours import MAX_EXPECTED_POINTS, ROOF_MEAN, roof_height
from arcpro_geo.tiling.synthetic import make_scene, write_scene_laz
from test_tags_prior import _run  # arcpro run on a cloud and a footprint file, its programs by id
from validators import invalid_features, run_val3dity


def _footprints(path, items):
    import pyogrio.raw

    ids = np.array([i for i, _ in items], dtype=object)
    pyogrio.raw.write(str(path), shapely.to_wkb(np.array([g for _, g in items], dtype=object)), [ids], ["id"],
                      layer="footprints", driver="GPKG", geometry_type="Polygon", crs="EPSG:28992")


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    d = tmp_path_factory.mktemp("neighbours")
    scene = make_scene(2, seed=5)
    laz = write_scene_laz(scene, d / "s.laz", 2_500, seed=5)  # about 0.7 points/m2: a sparse flight
    b = scene.buildings[0]
    items = [(x.id, shapely.box(x.x0, x.y0, x.x1, x.y1)) for x in scene.buildings]
    # a 2 x 1.5 m shed against b0's east wall, and a large empty lot against its north wall
    items.append(("shed", shapely.box(b.x1, b.y0 + 1, b.x1 + 2, b.y0 + 2.5)))
    items.append(("lot", shapely.box(b.x0, b.y1, b.x1, b.y1 + 4)))
    _footprints(d / "fp.gpkg", items)
    return scene, laz, d / "fp.gpkg"


def test_a_footprint_the_cloud_missed_takes_its_neighbours_height(city, tmp_path, val3dity):
    scene, laz, fp = city
    rows = _run(laz, fp, tmp_path / "run")
    shed = rows["shed"]
    assert (shed["verdict"], shed["reason"], shed["source"]) == ("degraded", "no_points", "neighbours")
    assert "modelled from its 1 neighbour: the footprint extruded to their median roof height" in shed["message"]
    (layer,) = shed["program"]["layers"]
    assert layer["h"] == pytest.approx(roof_height(rows[scene.buildings[0].id]["program"]), abs=1e-9)
    assert layer["h"] == pytest.approx(scene.buildings[0].height_m, abs=0.5)
    assert shed["program"]["ground_z"] == pytest.approx(rows[scene.buildings[0].id]["program"]["ground_z"], abs=0.2)
    lot = rows["lot"]  # 4 m x the house's width at the cloud's density: points were expected
    assert (lot["verdict"], lot["reason"], lot["source"]) == ("skipped", "no_points", None)
    assert "not modelled from its neighbours: at their density" in lot["message"] and "not built" in lot["message"]
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["sources"]["neighbours"] == 1
    assert not invalid_features(run_val3dity(val3dity, tmp_path / "run" / "city.city.json", tmp_path))


def test_no_neighbour_heights_leaves_it_skipped(city, tmp_path):
    _, laz, fp = city
    rows = _run(laz, fp, tmp_path / "run", "--no-neighbour-heights")
    assert (rows["shed"]["verdict"], rows["shed"]["source"]) == ("skipped", None)


def test_roof_height_is_the_tallest_parts_mean_roof():
    prog = {"ground_z": 2.0, "layers": [
        {"name": "L1", "parent": None, "h": 6.0, "contour": [[0, 0], [8, 0], [8, 6], [0, 6]],
         "roof": {"type": "gable", "rise": 3.0, "edge": 0}},
        {"name": "L2", "parent": None, "h": 3.0, "contour": [[8, 0], [12, 0], [12, 6], [8, 6]]}]}
    assert roof_height(prog) == pytest.approx(6.0 + 3.0 * ROOF_MEAN["gable"])
    assert MAX_EXPECTED_POINTS > 0
