"""``arcpro program``: check, show, convert, compile, render; exit codes and located errors."""
import json

import numpy as np
import pytest
import trimesh

from arcpro_geo.dsl import load_program, parse_program
from arcpro_geo.processing.cli import main

TEXT = """Φ = SetGround(z=0.0)
L1 = CreateLayer(parent=Φ, h=6.0, c=[(0.0, 0.0), (30.0, 0.0), (30.0, 20.0), (0.0, 20.0)])
L2 = CreateLayer(parent=L1, h=18.0, c=[(10.0, 5.0), (20.0, 5.0), (20.0, 15.0), (10.0, 15.0)])
L3 = CreateLayer(parent=L1, h=3.0, c=[(0.0, 0.0), (8.0, 0.0), (8.0, 20.0), (0.0, 20.0)])
"""


@pytest.fixture
def program_file(tmp_path):
    path = tmp_path / "tower.txt"
    path.write_text(TEXT, encoding="utf-8")
    return path


def test_check_ok(program_file, capsys):
    assert main(["program", "check", str(program_file)]) == 0
    out = capsys.readouterr().out
    assert "ok (3 layers" in out and "volume 5880" in out
    assert main(["program", "check", "--no-compile", str(program_file)]) == 0


def test_check_bad_program_exits_2_with_the_location(tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=L4, h=1.0, c=[(0, 0), (1, 0), (1, 1)])\n")
    assert main(["program", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "line 2, col" in err and "parent L4 is not defined" in err and str(bad) in err


def test_missing_file_exits_3(tmp_path, capsys):
    assert main(["program", "show", str(tmp_path / "nope.json")]) == 3
    assert "not found" in capsys.readouterr().err


def test_show_prints_the_tree_and_attributes(program_file, capsys):
    assert main(["program", "show", str(program_file)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "SetGround z=0"
    assert lines[1].startswith("  L1: h=6") and lines[2].startswith("    L2: h=18") and lines[3].startswith("    L3: h=3")
    assert "  layers: 3" in lines and "  max_height: 24" in lines and "  depth: 2" in lines


def test_convert_text_json_round_trip(program_file, tmp_path):
    js, back = tmp_path / "t.json", tmp_path / "back.txt"
    assert main(["program", "convert", str(program_file), "-o", str(js)]) == 0
    doc = json.loads(js.read_text())
    assert doc["layers"][1]["parent"] == "L1" and doc["ground_z"] == 0.0
    assert main(["program", "convert", str(js), "-o", str(back)]) == 0
    assert back.read_text() == TEXT
    assert load_program(js) == parse_program(TEXT)


def test_convert_rejects_unknown_output_extension(program_file, tmp_path, capsys):
    assert main(["program", "convert", str(program_file), "-o", str(tmp_path / "t.yaml")]) == 2
    assert ".json or .txt" in capsys.readouterr().err


@pytest.mark.parametrize("ext", ["obj", "ply", "glb"])
def test_compile_writes_a_watertight_mesh(program_file, tmp_path, ext):
    out = tmp_path / f"tower.{ext}"
    assert main(["program", "compile", str(program_file), "-o", str(out), "--id", "T1"]) == 0
    mesh = trimesh.load(out, process=False)
    if isinstance(mesh, trimesh.Scene):
        assert list(mesh.geometry) == ["T1"]
        mesh = mesh.to_geometry()
    mesh.merge_vertices()
    assert mesh.is_watertight and mesh.volume == pytest.approx(5880.0)


def test_compile_with_snap_and_bad_options(program_file, tmp_path, capsys):
    out = tmp_path / "t.obj"
    assert main(["program", "compile", str(program_file), "-o", str(out), "--snap", "0.1"]) == 0
    assert main(["program", "compile", str(program_file), "-o", str(tmp_path / "t.stl")]) == 2
    assert main(["program", "compile", str(program_file), "-o", str(out), "--snap", "-1"]) == 2
    assert "error" in capsys.readouterr().err


def test_render_writes_a_png(program_file, tmp_path):
    out = tmp_path / "tower.png"
    assert main(["program", "render", str(program_file), "-o", str(out), "--size", "320", "240"]) == 0
    from PIL import Image

    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (240, 320, 3)
    reds = (img[:, :, 0] > 150) & (img[:, :, 1] < 100) & (img[:, :, 2] < 100)
    assert reds.sum() > 500  # roofs are drawn in their colour
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20  # shaded, not blank


def test_help_reads_well(capsys):
    with pytest.raises(SystemExit):
        main(["program", "--help"])
    out = capsys.readouterr().out
    for action in ("check", "show", "convert", "compile", "render"):
        assert action in out
