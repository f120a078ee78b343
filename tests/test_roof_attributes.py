"""Roof attributes of programs (pitch, CityGML roof type code, 3DBAG-like heights, dominant
plane), the filter's roof vocabulary, and the writers carrying them into every format."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from arcpro_geo.dsl import Layer, Program, Roof, attributes
from arcpro_geo.export.filter import Subject, compile_filter

from needs import shared_path

RECT = ((0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0))


def one(roof, ground=2.0, h=10.0, contour=RECT):
    return Program(ground, (Layer("L1", None, h, contour, roof),))


def test_gable_pitch_heights_and_dominant_plane():
    a = attributes(one(Roof("gable", 5.0, 0)))          # ridge along x, 5 m up over a 5 m half-width
    assert a["roofs"] == ["gable"] and a["rises"] == [5.0] and a["pitches"] == [pytest.approx(45.0)]
    assert a["roof"] == "gable" and a["pitch"] == pytest.approx(45.0) and a["roof_type"] == 1030
    assert a["h_roof_min"] == pytest.approx(10.0, abs=1e-6) and a["h_roof_max"] == pytest.approx(15.0)
    # the height above the eaves is uniform on [0, 5] over the plan: median 2.5, p70 3.5
    assert a["h_roof_50p"] == pytest.approx(12.5, abs=0.1) and a["h_roof_70p"] == pytest.approx(13.5, abs=0.1)
    assert a["roof_n_planes"] == 2 and a["slope"] == pytest.approx(45.0)
    assert a["azimuth"] in (pytest.approx(180.0), pytest.approx(0.0))       # faces south or north
    b = attributes(one(Roof("gable", 5.0, 1)))           # ridge along y over a 10 m half-width
    assert b["pitch"] == pytest.approx(math.degrees(math.atan(0.5)))
    assert b["azimuth"] in (pytest.approx(90.0), pytest.approx(270.0))


def test_shed_hip_pyramid_and_flat():
    shed = attributes(one(Roof("shed", 2.0, 0)))         # low eave on the south wall, rises over 10 m
    assert shed["pitch"] == pytest.approx(math.degrees(math.atan(0.2))) and shed["roof_type"] == 1010
    assert shed["roof_n_planes"] == 1 and shed["azimuth"] == pytest.approx(180.0)
    assert shed["h_roof_50p"] == pytest.approx(11.0, abs=0.05)           # the eave 10 m up, + half the rise
    hip = attributes(one(Roof("hip", 3.0)))
    assert hip["pitch"] == pytest.approx(math.degrees(math.atan(3.0 / 5.0))) and hip["roof_type"] == 1040
    assert hip["roof_n_planes"] == 4 and hip["slope"] == pytest.approx(hip["pitch"])
    pyr = attributes(one(Roof("pyramid", 4.0), contour=((0, 0), (10, 0), (10, 10), (0, 10))))
    assert pyr["pitch"] == pytest.approx(math.degrees(math.atan(4.0 / 5.0))) and pyr["roof_type"] == 1070
    assert pyr["roof_n_planes"] == 4 and pyr["h_roof_max"] == pytest.approx(14.0)
    # the share of plan area where the pyramid is below a fraction t of its rise is 1 - (1 - t)^2
    assert pyr["h_roof_50p"] == pytest.approx(10 + 4 * (1 - math.sqrt(0.5)), abs=0.05)
    flat = attributes(one(None))
    assert flat["roof"] == "flat" and flat["roof_type"] == 1000 and flat["pitch"] == 0.0
    assert flat["azimuth"] is None and flat["slope"] == 0.0 and flat["roof_n_planes"] == 1
    assert flat["h_roof_min"] == flat["h_roof_max"] == flat["h_roof_50p"] == pytest.approx(10.0)


def test_combinations_and_the_buildings_roof():
    podium = Layer("L1", None, 6.0, ((0, 0), (40, 0), (40, 20), (0, 20)))
    tower = Layer("L2", "L1", 10.0, ((5, 5), (25, 5), (25, 15), (5, 15)), Roof("gable", 4.0, 0))
    a = attributes(Program(0.0, (podium, tower)))
    assert a["roofs"] == ["flat", "gable"] and a["roof_type"] == 1130       # flat and gable: a combination
    assert a["roof"] == "flat"            # the podium's visible roof (600 m²) beats the tower's (200 m²)
    assert a["h_roof_min"] == pytest.approx(6.0) and a["h_roof_max"] == pytest.approx(20.0)
    assert a["roof_n_planes"] == 3 and a["slope"] == 0.0 and a["azimuth"] is None
    big = Layer("L2", "L1", 10.0, ((0.25, 0.25), (39.75, 0.25), (39.75, 19.75), (0.25, 19.75)), Roof("hip", 4.0))
    b = attributes(Program(0.0, (podium, big)))
    assert b["roof"] == "hip" and b["roof_type"] == 1040    # the podium's 0.25 m ring: 3.7 % of the roof
    tiny = Layer("L2", "L1", 1.0, ((1, 1), (3, 1), (3, 3), (1, 3)), Roof("pyramid", 1.0))
    assert attributes(Program(0.0, (podium, tiny)))["roof_type"] == 1000      # a 0.5 % chimney cap


@pytest.mark.parametrize("expr, expected", [
    ('roof == "gable"', [True, False, False]),
    ('layer(1).roof == "hip"', [False, False, False]),
    ('layer(2).roof == "hip"', [False, True, False]),
    ("layer(1).pitch > 30", [True, False, False]),
    ("pitch > 30", [True, False, False]),
    ("roof_type == 1030", [True, False, False]),
    ("roof_type == 1130", [False, True, False]),
    ("any(l in layers: l.rise > 1)", [True, True, False]),
    ("h_roof_max - h_roof_min > 4", [True, True, False]),
    ("azimuth == null", [False, True, True]),         # the second one's dominant plane is its flat podium
])
def test_filter_roof_vocabulary(expr, expected):
    progs = [
        one(Roof("gable", 6.0, 0)),
        Program(0.0, (Layer("L1", None, 6.0, ((0, 0), (40, 0), (40, 20), (0, 20))),
                      Layer("L2", "L1", 3.0, ((5, 5), (15, 5), (15, 15), (5, 15)), Roof("hip", 2.0)))),
        one(None),
    ]
    assert [compile_filter(expr)(Subject(p)) for p in progs] == expected


def _records():
    from shapely.geometry import Polygon

    from arcpro_geo.compiler import compile_program
    from arcpro_geo.export.records import BuildingRecord

    x0, y0 = 85_000.0, 446_000.0
    out = []
    for i, roof in enumerate([Roof("gable", 5.0, 0), Roof("hip", 3.0), None]):
        c = tuple((x0 + 40 * i + x, y0 + y) for x, y in RECT)
        p = Program(1.0, (Layer("L1", None, 9.0, c, roof),))
        out.append(BuildingRecord(id=f"b{i}", footprint=Polygon(c), model=compile_program(p, id=f"b{i}"), program=p))
    out.append(BuildingRecord(id="skipped", verdict="skipped", reason="too_few_points"))
    return out


@pytest.mark.parametrize("fmt", ["cityjson", "cityjsonseq", "citygml", "gpkg", "parquet", "usd"])
def test_every_writer_carries_the_roof_attributes_and_the_filter_reads_them(tmp_path, fmt):
    from arcpro_geo.export import write_outputs
    from arcpro_geo.export.filter_files import matching_ids
    from arcpro_geo.export.records import CityMeta

    records = _records()
    path = write_outputs(records, CityMeta(crs="EPSG:7415"), tmp_path, fmt)[fmt]
    assert matching_ids(path, 'roof == "gable"') == ["b0"]
    assert matching_ids(path, "roof_type == 1040 and pitch > 30") == ["b1"]
    want = attributes(records[0].program)
    if fmt in ("cityjson", "cityjsonseq"):
        from arcpro_geo.export.read_cityjson import load_documents

        _, feats = load_documents(path)
        got = {oid: o["attributes"] for f in feats for oid, o in f["CityObjects"].items()}["b0"]
        assert got["roofs"] == ["gable"] and got["pitches"] == want["pitches"]
    elif fmt == "citygml":
        from arcpro_geo.export.citygml import read_citygml

        got = {b["id"]: b["attributes"] for b in read_citygml(path)}["b0"]
        assert got["roofs"] == ["gable"] and got["pitches"] == want["pitches"]
        text = path.read_text()
        assert text.count("<bldg:roofType") == 3 and ">1030</bldg:roofType>" in text
    elif fmt in ("gpkg", "parquet"):
        from arcpro_geo.export.index import read_index

        row = read_index(path).set_index("id").loc["b0"]
        got = {k: row[k] for k in row.index}
        assert json.loads(got["roofs"]) == ["gable"] and json.loads(got["pitches"]) == want["pitches"]
        assert int(got["roof_type"]) == 1030 and int(got["roof_n_planes"]) == 2
    else:
        from arcpro_geo.export.read_usd import read_usd

        got = {b.id: b.attributes for b in read_usd(path, load=False)}["b0"]
        got = {k.split(":")[-1]: v for k, v in got.items()}
        assert list(got["roofs"]) == ["gable"] and got["roofType"] == 1030 and got["roofNPlanes"] == 2
        got = dict(got, h_roof_50p=got["hRoof50p"], roof_type=got["roofType"])
    for key in ("h_roof_50p", "roof_type"):
        assert float(got[key]) == pytest.approx(want[key]), key
    assert got["roof"] == "gable" and float(got["pitch"]) == pytest.approx(45.0)


def test_citygml_with_roof_types_is_schema_valid(tmp_path):
    validator = shared_path("validators/validate.py")
    pytest.importorskip("xmlschema", reason="the CityGML 3.0 schema check needs xmlschema (pip install xmlschema)")
    if not validator.exists():
        pytest.skip(f"needs external: {validator}")
    from arcpro_geo.export.citygml import write_citygml
    from arcpro_geo.export.records import CityMeta

    path = write_citygml(_records(), CityMeta(crs="EPSG:7415"), tmp_path / "city.gml")
    r = subprocess.run([sys.executable, str(validator), "citygml", str(path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_a_wide_flat_ring_makes_a_combination():
    podium = Layer("L1", None, 6.0, ((0, 0), (40, 0), (40, 20), (0, 20)))
    big = Layer("L2", "L1", 10.0, ((1, 1), (39, 1), (39, 19), (1, 19)), Roof("hip", 4.0))
    a = attributes(Program(0.0, (podium, big)))
    assert a["roof"] == "hip" and a["roof_type"] == 1130      # the 1 m flat ring is 14.5 % of the roof


def test_a_contour_of_next_to_no_area_gets_attributes_not_an_error():
    """A model's program for a Delft building (stage-17 GIS checkpoint, programs alone): one layer
    whose contour is a sliver of 55 mm2 that no sample of the attribute grid falls inside. Writing
    the city files raised inside the roof attributes (argmax of nothing) and failed the whole
    export; the contour's vertices now stand for the layer."""
    import json
    from pathlib import Path

    from arcpro_geo.dsl import program_from_json
    from arcpro_geo.dsl.roofattrs import roof_attributes

    program = program_from_json(json.loads(
        (Path(__file__).parent / "fixtures" / "delft_predicted_sliver.program.json").read_text()))
    a = roof_attributes(program)
    eave = program.layers[0].h
    assert a["roof"] == "flat" and a["roof_n_planes"] == 1
    assert a["h_roof_min"] == pytest.approx(eave) and a["h_roof_max"] == pytest.approx(eave)
    assert a["h_roof_50p"] == pytest.approx(eave) and a["h_roof_70p"] == pytest.approx(eave)
