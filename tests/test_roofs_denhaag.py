"""A real pitched building reproduced by a hand-written program: Den Haag GUID_ADEE9247 (a gable
house with a flat-roofed annex on its long side) from ``../shared/data/lod2/DenHaag_01.city.json``.

The program (``tests/fixtures/denhaag_ADEE9247.program.json``, JSON form, EPSG:7415 metres) was
written from the reference's own numbers: the house's footprint corners, eaves at 10.319 m and
ridge at 14.711 m NAP (a 38° gable whose ridge runs parallel to the long facade), the annex's
footprint and its flat roof at 7.133 m, the lowest ground at 4.078 m.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from arcpro_geo.compiler import ROOF, compile_program
from arcpro_geo.dsl import Layer, Program, Roof, load_program
from arcpro_geo.bench.datasets import read_reference_buildings
from arcpro_geo.metrics.mesh import hausdorff
from needs import shared_data

FIXTURE = Path(__file__).parent / "fixtures" / "denhaag_ADEE9247.program.json"
BUILDING = "GUID_ADEE9247-A918-4D03-88B2-6C24E9B73938"


def _program() -> Program:
    """The fixture built with the dataclasses (independent of any JSON reader)."""
    doc = json.loads(FIXTURE.read_text())
    layers = []
    for item in doc["layers"]:
        roof = item.get("roof")
        layers.append(Layer(item["name"], item["parent"], float(item["h"]), tuple(map(tuple, item["contour"])),
                            None if roof is None else Roof(roof["type"], float(roof["rise"]), int(roof["edge"]))))
    return Program(float(doc["ground_z"]), tuple(layers))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The one building (with its parts) through the dataset loader, from a copy of the tile that
    holds only it (the loader would otherwise mesh all 844 buildings)."""
    doc = json.loads(shared_data("lod2/DenHaag_01.city.json").read_text())
    keep = {BUILDING, *doc["CityObjects"][BUILDING].get("children", [])}
    doc["CityObjects"] = {k: v for k, v in doc["CityObjects"].items() if k in keep}
    path = tmp_path_factory.mktemp("denhaag") / "one.city.json"
    path.write_text(json.dumps(doc))
    (ref,) = read_reference_buildings(path, "denhaag").buildings
    assert ref.id == BUILDING
    return ref


def test_hand_written_program_reproduces_the_den_haag_building(reference):
    assert reference.roof_class == "pitched"
    assert load_program(FIXTURE) == _program()  # the JSON reader agrees with the dataclasses
    model = compile_program(_program(), BUILDING)
    local = model.to_trimesh()
    local.vertices = local.vertices - np.asarray(reference.origin_m)
    hd = hausdorff(local, reference.to_trimesh(), samples=20000)
    assert hd < 0.1, hd  # metres (3.6 cm measured): millimetre coordinates, the annex's 5 mm higher floor
    # same roof faces: two 38° slopes and the annex's flat roof, downhill towards the facades
    roofs = sorted((round(s.slope), None if s.azimuth is None else round(s.azimuth)) for s in model.surfaces if s.kind == ROOF)
    assert [r[0] for r in roofs] == [0, 38, 38]
    az = [a for _, a in roofs if a is not None]
    assert abs(((az[0] - az[1]) % 360) - 180) <= 1
    area = {k: v for k, v in reference.area_by_kind_m2().items()}
    tri = model.vertices[model.faces[model.face_kind == ROOF]]
    roof_area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    assert roof_area == pytest.approx(area[ROOF], rel=0.02)
