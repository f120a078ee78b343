"""What a run says about itself: repairs recorded per building and counted, failures listed, file
permissions, ids that cannot break OBJ lines, one exit-code table, one name per option."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from arcpro_geo.dsl import (MIN_LAYER_AREA_M2, Layer, Program, REPAIR_KINDS, check_program, drop_small_layers,
                            repair_program, repair_program_report)
from arcpro_geo.processing.cli import EXIT_CODES, exit_codes_markdown, main

from test_run_common import base_args, inputs, read_lines, report  # noqa: F401  (fixture)

pytestmark = pytest.mark.timeout(300)
DOCS = Path(__file__).resolve().parents[1] / "docs"
BOX = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0))


def test_repair_report_names_every_change():
    p = Program(0.0, (Layer("L1", None, 5.0, BOX),
                      Layer("L2", "L1", 3.0, ((5.0, 5.0), (15.0, 5.0), (15.0, 8.0), (5.0, 8.0))),  # half outside
                      Layer("L3", "L1", -1.0, ((1.0, 1.0), (2.0, 1.0), (2.0, 2.0), (1.0, 2.0))),  # height <= 0
                      Layer("L4", "L1", 1.0, ((20.0, 20.0), (30.0, 20.0), (30.0, 30.0), (20.0, 30.0))),  # outside
                      Layer("L5", "L4", 1.0, ((21.0, 21.0), (22.0, 21.0), (22.0, 22.0), (21.0, 22.0))),
                      Layer("L6", "L2", 1.0, ((6.0, 6.0), (7.0, 7.0), (7.0, 6.0), (6.0, 7.0)))))  # bow tie
    fixed, repairs = repair_program_report(p)
    check_program(fixed)
    assert fixed == repair_program(p)
    kinds = [(r.kind, r.layer) for r in repairs]
    assert kinds == [("child_clipped", "L2"), ("height_fixed", "L3"), ("contour_fixed", "L6"), ("subtree_dropped", "L4")]
    assert "50% of its area removed" in repairs[0].detail and "1 descendant" in repairs[3].detail
    assert {r.kind for r in repairs} <= set(REPAIR_KINDS)
    _, none = repair_program_report(Program(0.0, (Layer("L1", None, 1.0, BOX),)))
    assert none == ()
    degenerate = Program(2.0, (Layer("L1", None, 1.0, ((0.0, 0.0), (1.0, 0.0), (0.0, 0.0), (1.0, 0.0))),))
    boxed, repairs = repair_program_report(degenerate)
    check_program(boxed)
    assert [r.kind for r in repairs][-1] == "box_substituted"


def test_docs_list_every_repair_kind():
    text = (DOCS / "run.md").read_text()
    for kind, meaning in REPAIR_KINDS.items():
        assert f"| `{kind}` | {meaning} |" in text, f"docs/run.md's repair table lacks {kind}"


def test_small_layers_are_dropped_with_their_children():
    tiny = ((1.0, 1.0), (1.4, 1.0), (1.4, 1.4), (1.0, 1.4))  # 0.16 m2
    p = Program(0.0, (Layer("L1", None, 5.0, BOX),
                      Layer("L2", "L1", 3.0, tiny),
                      Layer("L3", "L2", 1.0, ((1.1, 1.1), (1.2, 1.1), (1.2, 1.2), (1.1, 1.2))),
                      Layer("L4", "L1", 2.0, ((5.0, 5.0), (6.0, 5.0), (6.0, 6.0), (5.0, 6.0)))))  # 1 m2: kept
    kept, repairs = drop_small_layers(p, MIN_LAYER_AREA_M2)
    check_program(kept)
    assert [(l.parent, l.contour) for l in kept.layers] == [(None, BOX), ("L1", p.layers[3].contour)]
    assert [(r.kind, r.layer) for r in repairs] == [("small_layer_dropped", "L2")]
    assert "1 descendant" in repairs[0].detail and "0.16" in repairs[0].detail
    assert drop_small_layers(kept) == (kept, ())
    sliver = Program(0.2, (Layer("L1", None, 6.7, ((0.0, 0.0), (1.42, -1.83), (0.84, -1.08))),))  # 55 mm2
    none, repairs = drop_small_layers(sliver)
    assert none is None and [r.kind for r in repairs] == ["small_layer_dropped"]


def test_a_predicted_sliver_is_not_passed_off_as_the_building(inputs, tmp_path, monkeypatch):
    """A model that predicts a sliver as a building's only layer (seen on Delft: 55 mm2) gets no
    ``ok``, even with every fit check off: the program is refused and the footprint LOD1 written."""
    import arcpro_geo.processing.modelpass as modelpass
    from arcpro_geo.processing.predictor import Predicted

    class Sliver:
        model_id, model_hash, uses_footprints = "sliver", "0" * 64, False

        def predict_with_repairs(self, points, ground_z=None, footprints=None):
            out = []
            for pts in points:
                x, y = (float(v) for v in np.asarray(pts)[:, :2].mean(axis=0))
                out.append(Predicted(Program(0.0, (Layer("L1", None, 5.0, ((x, y), (x + 1.42, y - 1.83),
                                                                           (x + 0.84, y - 1.08))),))))
            return out

    monkeypatch.setattr(modelpass, "get_predictor", lambda spec: Sliver())
    out = tmp_path / "r"
    main(base_args(inputs, out, "--no-roof-fit", "--no-fit-vs-lod1", "--fallback-rmse-m", "1e9"))
    lines = [l for l in read_lines(out) if l["verdict"] != "skipped"]
    assert lines
    for line in lines:
        assert line["verdict"] == "failed" and line["reason"] == "compile_failed", line
        assert "smaller than 0.25 m2" in line["message"] and line["fallback"] == "lod1"
        assert line["program"] is not None and abs(line["program"]["layers"][0]["h"]) > 0


@pytest.fixture(scope="module")
def finished(inputs, tmp_path_factory):
    out = tmp_path_factory.mktemp("failures") / "r"
    old = os.umask(0o022)
    try:
        code = main(base_args(inputs, out, "--formats", "cityjson,obj"))
    finally:
        os.umask(old)
    return out, code


def test_repairs_are_recorded_and_counted(finished):
    out, _ = finished
    lines, rep = read_lines(out), report(out)
    per_kind: dict[str, int] = {}
    for line in lines:
        for r in line["repairs"]:
            assert set(r) == {"kind", "layer", "detail"} and r["kind"] in REPAIR_KINDS
            per_kind[r["kind"]] = per_kind.get(r["kind"], 0) + 1
    assert rep["repairs"] == dict(sorted(per_kind.items()))
    assert rep["repaired_buildings"] == sum(1 for l in lines if l["repairs"])
    assert rep["repaired_buildings"] > 0  # the random tiny model's programs always need some repair
    assert rep["failures"] == [] and rep["counts"]["failed"] == 0
    assert all(l["fallback"] == ("lod1" if l["verdict"] == "degraded" else None) for l in lines)


def test_run_files_follow_the_umask(finished):
    out, _ = finished
    modes = {p.name: p.stat().st_mode & 0o777 for p in out.iterdir() if p.is_file()}
    for name in ("programs.jsonl", "report.json", "city.city.json", "city.obj"):
        assert modes[name] == 0o644, (name, oct(modes[name]))


def test_atomic_write_respects_a_strict_umask(tmp_path):
    from arcpro_geo.processing.report import atomic_write_text

    old = os.umask(0o077)
    try:
        path = atomic_write_text(tmp_path / "x.json", "{}")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o600


def test_building_ids_cannot_inject_obj_lines(tmp_path):
    from arcpro_geo.compiler import compile_program, export_mesh
    from arcpro_geo.export.mesh import write_obj
    from arcpro_geo.export.records import BuildingRecord, CityMeta

    prog = Program(0.0, (Layer("L1", None, 3.0, BOX),))
    evil = "a\nv 0 0 0\nf 1 1 1\rx\x00"
    rec = BuildingRecord(id=evil, footprint=None, model=compile_program(prog, "b"), program=prog)
    write_obj([rec], CityMeta(crs="EPSG:28992", title="t\nv 9 9 9"), tmp_path / "city.obj")
    export_mesh(compile_program(prog, evil), tmp_path / "one.obj")
    for name in ("city.obj", "one.obj"):
        lines = (tmp_path / name).read_text().splitlines()
        n_vertices = sum(1 for l in lines if l.startswith("v "))
        assert n_vertices == len(compile_program(prog, "b").vertices), name
        assert [l for l in lines if l.startswith("o ")] == ["o a_v 0 0 0_f 1 1 1_x_"], name


def test_exit_code_table_is_the_declared_one_and_commands_use_it():
    table = exit_codes_markdown()
    assert table in (DOCS / "cli.md").read_text(), "docs/cli.md's exit-code table is stale: paste exit_codes_markdown()"
    assert [c for c, _ in EXIT_CODES] == [0, 1, 2, 3, 130, 141, 143, 70]
    import re

    commands = Path(__file__).resolve().parents[1] / "processing" / "commands"
    for path in commands.glob("*.py"):  # commands return the named codes, never bare numbers (but 0)
        bare = re.findall(r"return (?:[1-9]\d*|\d+ if .+ else \d+)[ \t]*$", path.read_text(), re.M)
        assert not bare, (path.name, bare)


@pytest.mark.parametrize("old, new", [(["--strategy", "beam"], ["--decoding", "beam"]),
                                      (["--out-dir", "{out}"], ["--out", "{out}"])])
def test_deprecated_predict_spellings_still_work(inputs, tmp_path, capsys, old, new):
    pts = tmp_path / "b.npy"
    np.save(pts, np.random.default_rng(0).random((60, 3)) * 10)
    fill = lambda args: [a.format(out=tmp_path / "o") for a in args]
    assert main(["predict", str(pts), "--model", inputs["model"], *fill(new)]) == 0
    first = capsys.readouterr()
    assert "is deprecated" not in first.err  # (the test's own folder name has the word in it)
    assert main(["predict", str(pts), "--model", inputs["model"], *fill(old)]) == 0
    again = capsys.readouterr()
    assert f"arcpro: note: {old[0]} is deprecated; use {new[0]}" in again.err
    assert again.out == first.out  # the same result either way
    if "--out" in new:
        assert json.loads((tmp_path / "o" / "b.json").read_text())["layers"]


def test_option_names_agree_across_commands():
    from arcpro_geo.processing.cli import build_parser
    from arcpro_geo.processing.options import RunOptions

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices
    flags = {name: {s for a in p._actions for s in a.option_strings if a.help != "==SUPPRESS=="}
             for name, p in sub.items()}
    assert "--decoding" in flags["predict"] and "--strategy" not in flags["predict"]
    assert "--out" in flags["predict"] and "--out-dir" not in flags["predict"]
    assert "--quiet" in flags["train"] and "--no-progress" not in flags["train"]
    # one name, two defaults: a run knows each footprint (a few points give a height), a single cloud
    # without its footprint needs enough points for the model to see an outline
    from arcpro_geo.processing.commands.predict import PREDICT_MIN_POINTS

    assert "--min-points" in flags["predict"] and "--min-points" in flags["run"]
    assert sub["predict"].get_default("min_points") == PREDICT_MIN_POINTS == 20
    assert RunOptions.__dataclass_fields__["min_points"].default == 1


def test_program_made_invalid_by_the_move_to_crs_coordinates_is_repaired_and_recorded(inputs, tmp_path, monkeypatch):
    """A valid local program whose reflex vertex sits 1e-13 m above an edge: moved by the tile
    origin (~1e5 m) the vertex rounds onto the edge and the contour touches itself. That used to
    be a compile failure; it is repaired in CRS coordinates and the repair is recorded."""
    import arcpro_geo.processing.modelpass as modelpass

    contour = ((0.0, 0.0), (10.0, 0.0), (10.0, 5.0), (5.0, 1e-13), (0.0, 5.0))
    program = Program(0.0, (Layer("L1", None, 5.0, contour),))
    check_program(program)

    class Fixed:
        model_id, model_hash = "fixed", "0" * 64

        def predict(self, points, ground_z=None):
            return [program for _ in points]

    monkeypatch.setattr(modelpass, "get_predictor", lambda spec: Fixed())
    out = tmp_path / "r"  # the decoded program as it is (the height refit and footprint fill would change it)
    assert main(base_args(inputs, out, "--no-footprint-prior", "--fallback-rmse-m", "1e9", "--no-height-refit")) == 0
    built = [l for l in read_lines(out) if l["program"] is not None]
    assert built and all(l["verdict"] == "ok" for l in built)
    for line in built:
        assert [r["kind"] for r in line["repairs"]] == ["contour_fixed"]
        assert line["repairs"][0]["detail"].startswith("in CRS coordinates: contour of L1")
    assert report(out)["repairs"] == {"contour_fixed": len(built)}
    # by default the footprint's uncovered part is added: that piece has the notch's vertex too, and
    # the repairs recorded are those of the program kept, each once
    filled = tmp_path / "filled"
    assert main(base_args(inputs, filled, "--no-footprint-prior", "--fallback-rmse-m", "1e9")) == 0
    for line in (l for l in read_lines(filled) if l["program"] is not None):
        layers = {layer["name"] for layer in line["program"]["layers"]}
        assert [r["kind"] for r in line["repairs"]].count("contour_fixed") == len(line["repairs"]) >= 1
        assert all(r["detail"].startswith("in CRS coordinates") and r["layer"] in layers for r in line["repairs"])
        assert len({r["layer"] for r in line["repairs"]}) == len(line["repairs"])


def test_a_footprint_reading_predictor_gets_each_buildings_footprint_in_its_frame(inputs, tmp_path, monkeypatch):
    import arcpro_geo.processing.modelpass as modelpass
    from shapely.geometry import Point, Polygon

    seen = []

    class Reader:
        model_id, model_hash, uses_footprints = "fp", "0" * 64, True

        def predict(self, points, ground_z=None):
            raise AssertionError("a footprint-reading predictor is called with its footprints")

        def predict_with_repairs(self, points, ground_z=None, footprints=None):
            from arcpro_geo.processing.predictor import Predicted

            seen.extend(zip(points, footprints))
            return [Predicted(Program(0.0, (Layer("L1", None, 5.0, tuple(r)),))) for r in footprints]

    monkeypatch.setattr(modelpass, "get_predictor", lambda spec: Reader())
    assert main(base_args(inputs, tmp_path / "r")) in (0, 1)
    assert seen
    for pts, ring in seen:  # the ring is in the points' local frame: it covers their xy
        poly = Polygon(ring)
        assert poly.is_valid
        inside = [poly.buffer(1.0).contains(Point(x, y)) for x, y, _ in pts[:50]]
        assert sum(inside) >= 0.9 * len(inside)
