"""Roofed buildings in the city formats: every roof face carries its slope and azimuth (CityJSON
semantic surface attributes, CityGML generic attributes), and the files stay schema-valid."""
from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest
from shapely.geometry import Polygon

from arcpro_geo.compiler import compile_program
from arcpro_geo.dsl import Layer, Program, Roof
from arcpro_geo.export.citygml import NS, write_citygml
from arcpro_geo.export.cityjson import write_cityjson
from arcpro_geo.export.records import BuildingRecord, CityMeta
from arcpro_geo.export.validate_cityjson import validate_file
from needs import shared_data

X0, Y0 = 85_000.0, 446_000.0
META = CityMeta(crs="EPSG:7415", title="roofs", model_id="test-model")


def _rect(x0, y0, x1, y1):
    return ((X0 + x0, Y0 + y0), (X0 + x1, Y0 + y0), (X0 + x1, Y0 + y1), (X0 + x0, Y0 + y1))


def _records():
    progs = {
        "gable": Program(1.0, (Layer("L1", None, 6.0, _rect(0, 0, 12, 8), Roof("gable", 3.0, 0)),)),
        "hip_dormer": Program(1.0, (
            Layer("L1", None, 6.0, _rect(20, 0, 32, 8), Roof("hip", 3.0)),
            Layer("L2", "L1", 1.5, _rect(24, 0, 27, 2.5), Roof("gable", 1.0, 1)),
        )),
        "shed": Program(1.0, (Layer("L1", None, 3.0, _rect(40, 0, 46, 4), Roof("shed", 1.0, 2)),)),
    }
    return [BuildingRecord(id=f"NL.{k}", footprint=Polygon(p.layers[0].contour), verdict="ok",
                           model=compile_program(p, k), model_id="test-model", tile="t") for k, p in progs.items()]


def test_cityjson_roof_faces_carry_slope_and_azimuth(tmp_path):
    path = write_cityjson(_records(), META, tmp_path / "roofs.city.json")
    report = validate_file(path)
    assert report.valid, report.errors
    doc = json.loads(path.read_text())
    gable = next(o for k, o in doc["CityObjects"].items() if "gable" in k and o.get("geometry"))
    sem = gable["geometry"][0]["semantics"]["surfaces"]
    roofs = [s for s in sem if s["type"] == "RoofSurface"]
    assert sorted(s["azimuth"] for s in roofs) == [0.0, 180.0]
    assert all(s["slope"] == pytest.approx(36.87, abs=0.01) for s in roofs)
    assert all("slope" not in s for s in sem if s["type"] != "RoofSurface")
    walls = [s for s in sem if s["type"] == "WallSurface"]
    assert len(walls) == 1  # walls share one semantic object; the gable ends are walls
    schema = shared_data("validators/validate.py")
    out = subprocess.run([sys.executable, str(schema), "cityjson", str(path)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr


def test_citygml_roof_surfaces_carry_slope_and_azimuth(tmp_path):
    path = write_citygml(_records(), META, tmp_path / "roofs.gml")
    root = ET.parse(path).getroot()
    roofs = root.findall(".//con:RoofSurface", NS)
    values = {}
    for r in roofs:
        for attr in r.findall("core:genericAttribute/gen:DoubleAttribute", NS):
            values.setdefault(attr.find("gen:name", NS).text, []).append(float(attr.find("gen:value", NS).text))
    assert len(values["slope"]) == len(roofs) and len(values["azimuth"]) == len(roofs)
    assert sorted(values["azimuth"][:2]) == [0.0, 180.0]  # the gable's two faces


def test_citygml_with_roofs_is_schema_valid(tmp_path):
    pytest.importorskip("xmlschema", reason="the CityGML XSD check needs the xmlschema package")
    path = write_citygml(_records(), META, tmp_path / "roofs.gml")
    schema = shared_data("validators/validate.py")
    out = subprocess.run([sys.executable, str(schema), "citygml", str(path)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
