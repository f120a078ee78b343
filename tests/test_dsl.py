"""Program core: text/JSON round trips, located errors, tree attributes."""
import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arcpro_geo.dsl import (
    Layer, Program, ProgramCheckError, ProgramError, ProgramSyntaxError, attributes, check_program,
    dumps_json, format_program, load_program, loads_json, parse_program, program_from_json,
    program_to_json, save_program,
)
from arcpro_geo.dsl.grammar import MAX_LAYERS, MAX_VERTICES_PER_CONTOUR

CANON = """Φ = SetGround(z=0.0)
L1 = CreateLayer(parent=Φ, h=10.0, c=[(0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0)])
L2 = CreateLayer(parent=Φ, h=3.0, c=[(20.0, 0.0), (26.0, 0.0), (26.0, 6.0), (20.0, 6.0)])
L3 = CreateLayer(parent=L1, h=4.5, c=[(2.0, 2.0), (8.0, 2.0), (8.0, 8.0), (2.0, 8.0)])
L4 = CreateLayer(parent=L1, h=7.25, c=[(12.0, 2.0), (18.0, 2.0), (15.0, 8.0)])
L5 = CreateLayer(parent=L3, h=2.0, c=[(3.0, 3.0), (7.0, 3.0), (7.0, 7.0), (3.0, 7.0)])
"""


def test_canonical_text_round_trips_exactly():
    p = parse_program(CANON)
    assert format_program(p) == CANON
    assert parse_program(format_program(p)) == p
    assert loads_json(dumps_json(p)) == p


def test_ascii_ground_positional_args_comments_and_ints():
    text = (
        "# a comment\n\nG = SetGround(0)\n"
        "L1 = CreateLayer(G, 10, [(0, 0), (20, 0), (20, 10), (0, 10)])  # trailing\n"
        "L2 = CreateLayer(c=[(1, 1), (5, 1), (5, 5)], h=2.5, parent=L1)\n"
    )
    p = parse_program(text)
    assert p.layers[0].parent is None and p.layers[1].parent == "L1"
    assert p.layers[1].h == 2.5 and p.ground_z == 0.0
    assert format_program(p).startswith("Φ = SetGround(z=0.0)\n")


def test_json_form_matches_the_documented_shape():
    p = parse_program(CANON)
    doc = program_to_json(p)
    assert doc["ground_z"] == 0.0
    assert doc["layers"][0] == {"name": "L1", "parent": None, "h": 10.0,
                                "contour": [[0.0, 0.0], [20.0, 0.0], [20.0, 10.0], [0.0, 10.0]]}
    assert program_from_json(json.loads(json.dumps(doc))) == p


@pytest.mark.parametrize("text, where, fragment", [
    ("Φ = SetGround(z=0.0)\nL3 = CreateLayer(parent=L4, h=1.0, c=[(0, 0), (1, 0), (1, 1)])\n",
     "line 2, col 25", "parent L4 is not defined before L3"),
    ("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=0.0, c=[(0, 0), (1, 0), (1, 1)])\n",
     "line 2, col 30", "positive finite"),
    ("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=inf, c=[(0, 0), (1, 0), (1, 1)])\n",
     "line 2, col 30", "positive finite"),
    ("Φ = SetGround(z=nan)\nL1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (1, 0), (1, 1)])\n",
     "line 1, col 17", "finite"),
    ("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (0, 1), (1, 0)])\n",
     "line 2, col 37", "clockwise"),
    ("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (2, 0), (0, 2), (2, 2)])\n",
     "line 2, col 37", "intersects itself"),
    ("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (1, 0)])\n",
     "line 2, col 37", "at least 3"),
    ("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=1.0 c=[(0, 0), (1, 0), (1, 1)])\n",
     "line 2, col 34", "expected ','"),
    ("Φ = SetGround(z=0.0)\nL1 = MakeLayer(parent=Φ, h=1.0, c=[(0, 0), (1, 0), (1, 1)])\n",
     "line 2, col 6", "unknown statement"),
    ("L1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (1, 0), (1, 1)])\n", "line 1, col 1", "must come first"),
    ("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (4, 0), (4, 4), (0, 4)])\n"
     "L2 = CreateLayer(parent=L1, h=1.0, c=[(1, 1), (9, 1), (9, 3), (1, 3)])\n",
     "line 3, col 38", "not inside its parent"),
    ("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (1, 0), (1, 1)])\n"
     "L1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (1, 0), (1, 1)])\n", "line 3, col 1", "defined twice"),
    ("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (1, 0), (1, 1)]\n",
     "line 2, col", "')' closing CreateLayer"),
    ("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (1, 0), (1, 1)]) $\n",
     "line 2, col 63", "unexpected character"),
])
def test_errors_name_line_column_and_reason(text, where, fragment):
    with pytest.raises(ProgramError) as e:
        parse_program(text)
    assert str(e.value).startswith(where), str(e.value)
    assert fragment in str(e.value)


def test_self_intersecting_contour_is_rejected():
    bowtie = "Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (2, 0), (2, 2), (1, -1), (0, 2)])\n"
    with pytest.raises(ProgramCheckError, match="intersects itself"):
        parse_program(bowtie)


def test_json_errors_name_the_path():
    doc = {"ground_z": 0.0, "layers": [
        {"name": "L1", "parent": None, "h": 5, "contour": [[0, 0], [1, 0], [1, 1]]},
        {"name": "L2", "parent": "L1", "h": "tall", "contour": [[0, 0], [1, 0], [1, 1]]}]}
    with pytest.raises(ProgramSyntaxError, match=r"layers\[1\]\.h"):
        program_from_json(doc)
    doc["layers"][1]["h"] = 1
    doc["layers"][1]["parent"] = "L9"
    with pytest.raises(ProgramCheckError, match=r"layers\[1\]\.parent: parent L9 is not defined before L2"):
        program_from_json(doc)


def test_cycles_are_impossible_parents_must_come_first():
    doc = {"ground_z": 0.0, "layers": [
        {"name": "A", "parent": "B", "h": 1, "contour": [[0, 0], [1, 0], [1, 1]]},
        {"name": "B", "parent": "A", "h": 1, "contour": [[0, 0], [1, 0], [1, 1]]}]}
    with pytest.raises(ProgramCheckError, match="not defined before A"):
        program_from_json(doc)


def test_limits_stop_hostile_programs_before_geometry():
    many = [[math.cos(t / 1000 * 6.283), math.sin(t / 1000 * 6.283)] for t in range(MAX_VERTICES_PER_CONTOUR + 1)]
    with pytest.raises(ProgramCheckError, match="limit"):
        program_from_json({"ground_z": 0, "layers": [{"name": "L1", "parent": None, "h": 1, "contour": many}]})
    layers = [{"name": f"L{i}", "parent": None, "h": 1, "contour": [[0, 0], [1, 0], [1, 1]]}
              for i in range(MAX_LAYERS + 1)]
    with pytest.raises(ProgramCheckError, match="exceed the limit"):
        program_from_json({"ground_z": 0, "layers": layers})
    with pytest.raises(ProgramSyntaxError):
        parse_program("Φ = SetGround(z=0.0)\n" + "x" * (2 << 20))


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet="Φ=SetGroundCreaLy(parent,hc)[]0123456789.-+e \nL_G#", max_size=200))
def test_fuzzed_text_never_crashes(text):
    try:
        p = parse_program(text)
    except ProgramError as e:
        assert e.where is None or e.where.startswith(("line", "ground_z", "layers"))
    else:
        check_program(p)


def test_files_by_extension(tmp_path):
    p = parse_program(CANON)
    for name in ("b.txt", "b.json"):
        save_program(p, tmp_path / name)
        assert load_program(tmp_path / name) == p
    assert (tmp_path / "b.txt").read_text() == CANON
    (tmp_path / "bad.txt").write_text("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=L0, h=1, c=[(0,0),(1,0),(1,1)])\n")
    with pytest.raises(ProgramError, match=r"bad\.txt: line 2"):
        load_program(tmp_path / "bad.txt")
    with pytest.raises(FileNotFoundError):
        load_program(tmp_path / "missing.json")


def test_tree_utilities_and_attributes():
    p = parse_program(CANON)
    assert [l.name for l in p.bfs()] == ["L1", "L2", "L3", "L4", "L5"]
    assert p.depth == 3
    assert p.depth_of() == {"L1": 1, "L2": 1, "L3": 2, "L4": 2, "L5": 3}
    assert p.children_map()["L1"] == ["L3", "L4"]
    assert p.parent_map()["L5"] == "L3"
    assert p.base_z()["L5"] == 14.5
    assert p.max_height == 17.25  # L1 (10) + L4 (7.25)
    a = attributes(p)
    assert a["layers"] == 5 and a["roots"] == 2 and a["depth"] == 3
    assert a["footprint_area"] == pytest.approx(200 + 36)
    assert a["vertices"] == 4 + 4 + 4 + 3 + 4
    assert a["max_children"] == 2
    assert p.layers[3].area == pytest.approx(18.0)
    assert p.layers[0].perimeter == pytest.approx(60.0)


def test_canonical_names_reorders_breadth_first():
    dfs = Program(1.0, (
        Layer("a", None, 2.0, ((0, 0), (10, 0), (10, 10), (0, 10))),
        Layer("b", "a", 1.0, ((1, 1), (4, 1), (4, 4), (1, 4))),
        Layer("c", "b", 1.0, ((2, 2), (3, 2), (3, 3), (2, 3))),
        Layer("d", "a", 1.0, ((5, 5), (9, 5), (9, 9), (5, 9))),
    ))
    c = dfs.canonical_names()
    assert [(l.name, l.parent) for l in c.layers] == [("L1", None), ("L2", "L1"), ("L3", "L1"), ("L4", "L2")]
    check_program(c)


def test_documented_examples_parse_canonically_and_compile():
    import pathlib

    from arcpro_geo.compiler import compile_program

    folder = pathlib.Path(__file__).resolve().parents[1] / "docs" / "examples"
    files = sorted(folder.glob("*.txt"))
    assert len(files) >= 3
    for f in files:
        text = f.read_text()
        p = parse_program(text)
        assert format_program(p) == text, f.name
        assert compile_program(p, id=f.stem).to_trimesh().is_watertight


# --- roofs ----------------------------------------------------------------------------------------
ROOFED = """Φ = SetGround(z=0.0)
L1 = CreateLayer(parent=Φ, h=10.0, c=[(0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0)])
L2 = CreateLayer(parent=L1, h=3.0, c=[(2.0, 2.0), (8.0, 2.0), (8.0, 8.0), (2.0, 8.0)], roof=Gable(rise=3.0, edge=0))
L3 = CreateLayer(parent=L1, h=2.5, c=[(12.0, 2.0), (18.0, 2.0), (18.0, 8.0), (12.0, 8.0)], roof=Hip(rise=2.0))
L4 = CreateLayer(parent=L3, h=1.0, c=[(13.0, 3.0), (15.0, 3.0), (14.0, 5.0)], roof=Pyramid(rise=1.5))
L5 = CreateLayer(parent=L1, h=1.0, c=[(9.0, 1.0), (11.0, 1.0), (11.0, 9.0), (9.0, 9.0)], roof=Shed(rise=0.5, edge=3))
"""


def test_roofs_round_trip_in_text_and_json():
    from arcpro_geo.dsl import Roof

    p = parse_program(ROOFED)
    assert format_program(p) == ROOFED
    assert [l.roof for l in p.layers] == [None, Roof("gable", 3.0, 0), Roof("hip", 2.0, 0),
                                          Roof("pyramid", 1.5, 0), Roof("shed", 0.5, 3)]
    doc = program_to_json(p)
    assert "roof" not in doc["layers"][0]
    assert doc["layers"][1]["roof"] == {"type": "gable", "rise": 3.0, "edge": 0}
    assert doc["layers"][2]["roof"] == {"type": "hip", "rise": 2.0}
    assert program_from_json(json.loads(json.dumps(doc))) == p
    assert loads_json(dumps_json(p)) == p
    # flat spelled out, keywords in any order, positional roof arguments, a trailing comma
    text = ("G = SetGround(0)\nL1 = CreateLayer(roof=Flat(), c=[(0, 0), (4, 0), (4, 4), (0, 4)], parent=G, h=3)\n"
            "L2 = CreateLayer(L1, 1, [(1, 1), (3, 1), (3, 3), (1, 3)], Gable(2, 1),)\n"
            "L3 = CreateLayer(L1, 1, [(0, 0), (1, 0), (1, 1)], roof=Shed(edge=2, rise=0.5))\n")
    q = parse_program(text, check=False)
    assert q.layers[0].roof is None and q.layers[1].roof == Roof("gable", 2.0, 1)
    assert q.layers[2].roof == Roof("shed", 0.5, 2)
    doc = {"ground_z": 0, "layers": [{"name": "L1", "parent": None, "h": 3,
                                      "contour": [[0, 0], [4, 0], [4, 4], [0, 4]], "roof": {"type": "flat"}}]}
    assert program_from_json(doc).layers[0].roof is None


@pytest.mark.parametrize("roof, where, fragment", [
    ("roof=Mansard(rise=1.0)", "line 2, col 76", "expected a roof"),
    ("roof=Gable(rise=1.0)", "line 2, col 76", "Gable needs an edge"),
    ("roof=Hip(edge=1)", "line 2, col 76", "Hip needs a rise"),
    ("roof=Gable(rise=1.0, edge=1.5)", "line 2, col 97", "non-negative integer"),
    ("roof=Gable(rise=1.0, slope=3)", "line 2, col 92", "unknown roof argument"),
    ("roof=Gable(rise=-1.0, edge=0)", "line 2, col 76", "roof of L1 (gable): a gable roof needs a positive rise"),
    ("roof=Gable(rise=nan, edge=0)", "line 2, col 76", "finite"),
    ("roof=Hip(rise=inf)", "line 2, col 76", "finite"),
    ("roof=Hip(rise=1e6)", "line 2, col 76", "times the layer's extent"),
    ("roof=Gable(rise=1.0, edge=4)", "line 2, col 76", "edge 4 is out of range: the contour has 4 edges"),
    ("roof=Hip(rise=1.0, edge=2)", "line 2, col 76", "a hip roof takes no edge"),
    ("roof=Flat(rise=2.0)", "line 2, col 76", "a flat roof has no rise"),
    ("roof=Hip(rise=1.0), roof=Hip(rise=1.0)", "line 2, col 91", "closing CreateLayer, found 'roof'"),
])
def test_roof_errors_name_the_layer_and_where(roof, where, fragment):
    text = f"Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (4, 0), (4, 4), (0, 4)], {roof})\n"
    with pytest.raises(ProgramError) as e:
        parse_program(text)
    assert str(e.value).startswith(where), str(e.value)
    assert fragment in str(e.value)


@pytest.mark.parametrize("change, where, fragment", [
    ({"roof": {"type": "gable", "rise": 1.0, "edge": 0, "pitch": 30}}, r"layers\[0\]\.roof", "unknown key 'pitch'"),
    ({"roof": {"type": "mansard", "rise": 1.0}}, r"layers\[0\]\.roof", "unknown roof type 'mansard'"),
    ({"roof": {"type": "gable", "rise": 1.0}}, r"layers\[0\]\.roof", "missing key 'edge'"),
    ({"roof": {"type": "hip"}}, r"layers\[0\]\.roof", "missing key 'rise'"),
    ({"roof": {"type": "hip", "rise": "high"}}, r"layers\[0\]\.roof\.rise", "expected a number"),
    ({"roof": {"type": "shed", "rise": 1.0, "edge": 9}}, r"layers\[0\]\.roof", r"roof of L1 \(shed\): edge 9 is out of range"),
    ({"roof": {"type": "shed", "rise": 1.0, "edge": True}}, r"layers\[0\]\.roof\.edge", "integer"),
    ({"roof": {"type": "flat", "rise": 1.0}}, r"layers\[0\]\.roof", "a flat roof has no rise"),
    ({"roof": "gable"}, r"layers\[0\]\.roof", "must be an object"),
    ({"height": 3}, r"layers\[0\]", "unknown key 'height'"),
])
def test_json_roof_and_unknown_key_errors(change, where, fragment):
    layer = {"name": "L1", "parent": None, "h": 3, "contour": [[0, 0], [4, 0], [4, 4], [0, 4]]}
    layer.update(change)
    with pytest.raises(ProgramError, match=f"{where}: .*{fragment}"):
        program_from_json({"ground_z": 0, "layers": [layer]})
    with pytest.raises(ProgramSyntaxError, match=r"\$: unknown key 'crs'"):
        program_from_json({"ground_z": 0, "layers": [], "crs": "EPSG:28992"})


def test_check_command_reports_roof_errors(tmp_path, capsys):
    from arcpro_geo.processing.cli import main

    f = tmp_path / "bad.txt"
    f.write_text("Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (4, 0), (4, 4), (0, 4)], "
                 "roof=Gable(rise=1.0, edge=7))\n")
    assert main(["program", "check", "--no-compile", str(f)]) == 2
    err = capsys.readouterr().err
    assert "bad.txt: line 2, col 76" in err and "roof of L1 (gable): edge 7 is out of range" in err
    g = tmp_path / "good.json"
    g.write_text(dumps_json(parse_program(ROOFED)))
    assert main(["program", "check", "--no-compile", str(g)]) == 0


_coord = st.integers(-1000, 1000).map(lambda k: k / 8)


@st.composite
def roofed_programs(draw):
    """Valid programs: axis-aligned nested rectangles, each layer flat or with any roof."""
    from arcpro_geo.dsl import Roof

    layers = []
    boxes = {}
    for i in range(1, draw(st.integers(1, 5)) + 1):
        parent = draw(st.sampled_from([None] + [f"L{k}" for k in range(1, i)]))
        if parent is None:
            x0, y0 = draw(_coord), draw(_coord)
            w, d = draw(st.integers(8, 400)) / 8, draw(st.integers(8, 400)) / 8
        else:
            px0, py0, pw, pd = boxes[parent]
            x0, y0, w, d = px0 + pw / 4, py0 + pd / 4, pw / 2, pd / 2
        boxes[f"L{i}"] = (x0, y0, w, d)
        c = ((x0, y0), (x0 + w, y0), (x0 + w, y0 + d), (x0, y0 + d))
        kind = draw(st.sampled_from(["flat", "shed", "gable", "hip", "pyramid"]))
        roof = None
        if kind != "flat":
            rise = draw(st.floats(1e-3, 5 * min(w, d), allow_nan=False, allow_infinity=False))
            roof = Roof(kind, rise, draw(st.integers(0, 3)) if kind in ("shed", "gable") else 0)
        h = draw(st.floats(0.1, 100, allow_nan=False, allow_infinity=False))
        layers.append(Layer(f"L{i}", parent, h, c, roof))
    return Program(draw(st.floats(-100, 100, allow_nan=False)), tuple(layers))


@settings(max_examples=150, deadline=None)
@given(roofed_programs())
def test_roofed_programs_round_trip_exactly(p):
    check_program(p)
    text = format_program(p)
    assert parse_program(text) == p
    assert format_program(parse_program(text)) == text
    assert loads_json(dumps_json(p)) == p


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet="Φ=SetGroundCreaLy(parent,hc)[]0123456789.-+e \nL_G#roofGableHipShdPyrmitFlg", max_size=220))
def test_fuzzed_roof_text_never_crashes(text):
    prefix = "Φ = SetGround(z=0.0)\nL1 = CreateLayer(parent=Φ, h=1.0, c=[(0, 0), (4, 0), (4, 4), (0, 4)], roof="
    for t in (text, prefix + text):
        try:
            p = parse_program(t)
        except ProgramError as e:
            assert e.where is None or e.where.startswith(("line", "ground_z", "layers"))
        else:
            check_program(p)
