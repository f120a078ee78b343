"""``arcpro run`` exports the models its pass compiled (recorded as meshes in the manifest) instead
of compiling every building again; the files equal those ``arcpro export`` writes from the run
directory (which compiles); a resumed run compiles nothing, its first part's meshes being in the
manifest too, and only the buildings whose mesh is missing (a manifest of an older version) are
compiled, to the same files."""
from __future__ import annotations

import json

import pytest

from arcpro_geo.export import run_dir as run_dir_mod
from arcpro_geo.processing.cli import main
from arcpro_geo.processing.manifest import RunManifest

from test_run_common import base_args, inputs, manifest_count, read_lines  # noqa: F401


def _counting(monkeypatch):
    calls: list[str] = []
    real = run_dir_mod.compile_program

    def counted(program, id=""):
        calls.append(id)
        return real(program, id)

    monkeypatch.setattr(run_dir_mod, "compile_program", counted)
    return calls


def _city(path):
    doc = json.loads(path.read_text())
    doc.pop("metadata", None)
    return doc


def test_run_exports_its_own_models(inputs, tmp_path, monkeypatch):
    calls = _counting(monkeypatch)
    out = tmp_path / "run"
    assert main(base_args(inputs, out, "--formats", "cityjson")) == 0
    with_program = [l["id"] for l in read_lines(out) if l["program"] is not None]
    assert with_program and calls == []  # nothing compiled twice
    again = tmp_path / "export"
    assert main(["export", str(out), "--formats", "cityjson", "--out", str(again)]) == 0
    assert calls == []  # the re-export writes the meshes the run stored, compiling nothing
    assert _city(again / "city.city.json") == _city(out / "city.city.json")
    (out / "manifest.sqlite").rename(tmp_path / "manifest.sqlite")  # without them: every program compiled
    fresh = tmp_path / "compiled"
    assert main(["export", str(out), "--formats", "cityjson", "--out", str(fresh)]) == 0
    assert sorted(calls) == sorted(with_program)
    assert _city(fresh / "city.city.json") == _city(out / "city.city.json")


def test_export_compiles_a_program_edited_after_the_run(inputs, tmp_path, monkeypatch):
    """A program changed in programs.jsonl after the run stored its mesh is compiled again (its
    stored mesh no longer has the program's volume), the others are the stored meshes."""
    out = tmp_path / "run"
    assert main(base_args(inputs, out, "--formats", "cityjson")) == 0
    lines = (out / "programs.jsonl").read_text().splitlines()
    docs = [json.loads(l) for l in lines]
    k = next(i for i, d in enumerate(docs) if d["program"] is not None)
    layer = docs[k]["program"]["layers"][0]
    layer["h"] = float(layer["h"]) + 1.5  # a storey higher
    (out / "programs.jsonl").write_text("\n".join(json.dumps(d) for d in docs) + "\n")
    calls = _counting(monkeypatch)
    again = tmp_path / "export"
    assert main(["export", str(out), "--formats", "cityjson", "--out", str(again)]) == 0
    assert calls == [docs[k]["id"]]
    city = json.loads((again / "city.city.json").read_text())
    from arcpro_geo.dsl import program_from_json

    want = program_from_json(docs[k]["program"])
    obj = city["CityObjects"][docs[k]["id"]]
    assert obj["attributes"]["max_height"] == pytest.approx(want.max_height)
    def indices(b):
        return [b] if isinstance(b, int) else [i for x in b for i in indices(x)]

    scale, shift = city["transform"]["scale"][2], city["transform"]["translate"][2]
    own = {i for g in obj["geometry"] for i in indices(g["boundaries"])}
    top = max(city["vertices"][i][2] * scale + shift for i in own)
    assert top == pytest.approx(want.ground_z + want.max_height, abs=2e-3)  # the edited storey is in the geometry


def _interrupted_after_four(inputs, out, monkeypatch) -> None:
    """Run into ``out`` and stop it (Ctrl-C) once 4 buildings are recorded."""
    record = RunManifest.record

    def record_then_stop(self, result):
        record(self, result)
        if manifest_count(out) == 4:
            raise KeyboardInterrupt

    monkeypatch.setattr(RunManifest, "record", record_then_stop)
    assert main(base_args(inputs, out, "--formats", "cityjson")) == 130
    monkeypatch.setattr(RunManifest, "record", record)


def test_resumed_run_compiles_only_buildings_without_a_stored_mesh(inputs, tmp_path, monkeypatch):
    out = tmp_path / "run"
    _interrupted_after_four(inputs, out, monkeypatch)
    first = _recorded_ids(out)
    assert len(first) == 4
    import sqlite3

    with sqlite3.connect(out / "manifest.sqlite") as db:  # as an older version's manifest: no meshes
        lost = {r[0] for r in db.execute("select id from meshes")}
        db.execute("delete from meshes")
    assert lost and lost <= first
    calls = _counting(monkeypatch)
    assert main(base_args(inputs, out, "--formats", "cityjson,usd,gpkg")) == 0
    with_program = {l["id"] for l in read_lines(out) if l["program"] is not None}
    assert with_program & first and with_program - first  # both kinds are there
    assert set(calls) == lost and len(calls) == len(set(calls))  # each compiled once, for every format
    again = tmp_path / "export"
    assert main(["export", str(out), "--formats", "cityjson,usd", "--out", str(again)]) == 0
    assert (again / "city.city.json").read_bytes() == (out / "city.city.json").read_bytes()


def test_resumed_run_compiles_nothing(inputs, tmp_path, monkeypatch):
    out = tmp_path / "run"
    _interrupted_after_four(inputs, out, monkeypatch)
    calls = _counting(monkeypatch)
    assert main(base_args(inputs, out, "--formats", "cityjson")) == 0
    assert calls == []
    assert len(read_lines(out)) == len(inputs["ids"])


def _recorded_ids(out) -> set[str]:
    import sqlite3

    with sqlite3.connect(out / "manifest.sqlite") as db:
        return {r[0] for r in db.execute("select id from results")}
