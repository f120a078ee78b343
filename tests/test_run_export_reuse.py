"""``arcpro run`` exports the models its pass compiled (recorded as meshes in the manifest) instead
of compiling every building again; the files equal those ``arcpro export`` writes from the run
directory (which compiles); a resumed run compiles nothing, its first part's meshes being in the
manifest too, and only the buildings whose mesh is missing (a manifest of an older version) are
compiled, to the same files."""
from __future__ import annotations

import json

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
    assert sorted(calls) == sorted(with_program)  # the re-export compiles each program
    assert _city(again / "city.city.json") == _city(out / "city.city.json")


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
