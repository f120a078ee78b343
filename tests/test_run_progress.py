"""``arcpro run --progress json``: the machine-readable progress stream a driving program reads
(the QGIS plugin), and the plugin's own runner (``arcpro_geo/qgis_plugin/arcpro_cli.py``, plain
Python: it runs here without QGIS): finding the executable, following a real run's events, and a
cancel on an event (SIGINT) that stops the run cleanly and resumably."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from arcpro_geo.processing.faults import FAULT_ENV
from arcpro_geo.processing.progress import JSON_EVENTS
from arcpro_geo.qgis_plugin import arcpro_cli

from test_run_common import REPO, base_args, inputs, manifest_count, read_lines, report, run_cli  # noqa: F401

pytestmark = pytest.mark.timeout(400)
ARGS = ("--formats", "gpkg", "--batch-points", "2500")
ARCPRO = str(Path(sys.executable).with_name("arcpro"))


def events_of(stderr: str) -> list[dict]:
    return [e for e in map(arcpro_cli.parse_event, stderr.splitlines()) if e is not None]


def test_json_progress_reports_every_building_and_the_outputs(inputs, tmp_path):
    out = tmp_path / "r"
    proc = run_cli(*base_args(inputs, out, *ARGS, "--progress", "json"))
    assert proc.returncode == 0, proc.stderr
    evs = events_of(proc.stderr)
    assert {e["event"] for e in evs} <= set(JSON_EVENTS)
    assert "\r" not in proc.stderr, "a progress bar was drawn beside the JSON stream"
    start, finished = evs[0], evs[-1]
    n = len(inputs["ids"])
    assert start == {"event": "start", "run_dir": str(out), "footprints": n, "recorded": 0, "pending": n - 1}
    done = [e["done"] for e in evs if e["event"] == "progress" and e["stage"] == "buildings"]
    assert done == list(range(1, n)), "one event per recorded building (the rejected sliver is recorded first)"
    assert all(e["total"] == n - 1 for e in evs if e["event"] == "progress" and e["stage"] == "buildings")
    points = [e for e in evs if e["event"] == "progress" and e["stage"] == "reading points"]
    assert points and points[-1]["done"] == points[-1]["total"] > 0
    assert finished["event"] == "finished"
    assert finished["counts"] == report(out)["counts"] and finished["report"] == str(out / "report.json")
    assert Path(finished["outputs"]["gpkg"]).is_file()
    assert proc.stdout == "", "--quiet: no summary"


def test_a_bad_progress_mode_is_a_configuration_error(inputs, tmp_path):
    proc = run_cli(*base_args(inputs, tmp_path / "r", "--progress", "xml"))
    assert proc.returncode == 2
    assert "--progress" in proc.stderr and "bar, json, none" in proc.stderr and "Traceback" not in proc.stderr


def test_runner_cancel_on_an_event_stops_cleanly_and_the_run_resumes(inputs, tmp_path):
    """What the plugin does on Cancel, without QGIS: SIGINT once the stream reports a building. The
    run waits after its 3rd record (ARCPRO_FAULT=wait-after:3: the rejected sliver, recorded before the
    model pass, then two buildings; the first one's event has been written), so the cancel lands
    mid-run."""
    out, ref = tmp_path / "r", tmp_path / "ref"
    args = base_args(inputs, out, *ARGS, "--progress", "json")[:]
    seen = []

    def canceled() -> bool:
        return any(e["event"] == "progress" and e["stage"] == "buildings" for e in seen)

    env = dict(os.environ, OMP_NUM_THREADS="1", **{FAULT_ENV: "wait-after:3"})
    res = arcpro_cli.run_arcpro(ARCPRO, args, on_event=seen.append, is_canceled=canceled, environ=env, cwd=REPO)
    assert res.cancelled and res.returncode == 130, res.stderr
    # the sliver and building 1 are recorded when the event comes; building 2 may be too before SIGINT lands
    assert seen[-1]["event"] == "interrupted" and seen[-1]["recorded"] == manifest_count(out) in (2, 3)
    assert not (out / "report.json").exists()
    assert any("rerun the same command to resume" in l for l in res.stderr)
    # the same command resumes it (no fault now) and writes what an uninterrupted run writes
    env.pop(FAULT_ENV)
    again = arcpro_cli.run_arcpro(ARCPRO, args, environ=env, cwd=REPO)
    assert again.returncode == 0 and not again.cancelled, again.stderr
    assert again.events[0]["recorded"] == seen[-1]["recorded"] and again.events[-1]["event"] == "finished"
    assert run_cli(*base_args(inputs, ref, *ARGS)).returncode == 0
    assert (out / "programs.jsonl").read_text() == (ref / "programs.jsonl").read_text()
    assert report(out)["resumed"] is True and [l["id"] for l in read_lines(out)] == inputs["ids"]


def test_runner_reports_errors_and_lines(inputs, tmp_path):
    lines = []
    res = arcpro_cli.run_arcpro(ARCPRO, ["run", "--points", str(tmp_path / "none.laz"), "--footprints",
                                         inputs["footprints"], "--out", str(tmp_path / "r"), "--progress", "json"],
                                on_line=lambda s, l: lines.append((s, l)))
    assert res.returncode == 3 and not res.cancelled
    assert "arcpro run: error:" in res.error and "none.laz" in res.error
    assert ("stderr", res.error) in lines


def _exe(path: Path) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("#!/bin/sh\n")
    path.chmod(0o755)
    return str(path)


def test_find_arcpro_order_setting_env_record_path(tmp_path, monkeypatch):
    a, b = _exe(tmp_path / "a" / "arcpro"), _exe(tmp_path / "venv" / "bin" / "arcpro")
    c = _exe(tmp_path / "onpath" / "arcpro")
    env = {"PATH": str(tmp_path / "onpath"), arcpro_cli.ENV_VAR: str(tmp_path / "venv")}
    monkeypatch.setattr(arcpro_cli, "recorded_arcpro", lambda: "")
    assert arcpro_cli.find_arcpro(a, env) == a  # the Processing setting first
    assert arcpro_cli.find_arcpro("", env) == b  # then $ARCPRO_EXECUTABLE (a venv folder: bin/arcpro)
    monkeypatch.setattr(arcpro_cli, "recorded_arcpro", lambda: str(tmp_path / "a"))
    assert arcpro_cli.find_arcpro("", {"PATH": env["PATH"]}) == a  # then the install that built the zip
    monkeypatch.setattr(arcpro_cli, "recorded_arcpro", lambda: str(tmp_path / "gone" / "arcpro"))
    assert arcpro_cli.find_arcpro("", {"PATH": env["PATH"]}) == c  # then PATH
    with pytest.raises(arcpro_cli.ArcproNotFound) as e:  # a configured path that is wrong is an error
        arcpro_cli.find_arcpro("", {"PATH": env["PATH"], arcpro_cli.ENV_VAR: str(tmp_path / "typo")})
    assert "$ARCPRO_EXECUTABLE is " in str(e.value) and "typo" in str(e.value)
    with pytest.raises(arcpro_cli.ArcproNotFound) as e:
        arcpro_cli.find_arcpro(str(tmp_path / "nothing"), env)
    assert "'arcpro executable' is " in str(e.value) and "nothing" in str(e.value)
    with pytest.raises(arcpro_cli.ArcproNotFound) as e:
        arcpro_cli.find_arcpro("", {"PATH": str(tmp_path)})
    msg = str(e.value)
    assert "gone" in msg and "PATH" in msg and "ARCPRO_EXECUTABLE" in msg and "pip install" in msg


def test_child_environment_drops_qgis_python_paths():
    env = arcpro_cli.child_environment({"PYTHONPATH": "/usr/share/qgis/python", "PYTHONHOME": "/usr", "HOME": "/h"})
    assert env == {"HOME": "/h"}


def test_a_run_started_with_sigint_ignored_still_stops_on_sigint(inputs, tmp_path):
    """A GUI or a shell's background job may start arcpro with SIGINT ignored; the run installs
    Ctrl-C's handler itself, so the plugin's cancel (SIGINT) still stops it cleanly."""
    out = tmp_path / "r"
    env = dict(os.environ, OMP_NUM_THREADS="1", **{FAULT_ENV: "wait-after:3"})
    proc = subprocess.Popen([ARCPRO, *base_args(inputs, out, *ARGS, "--progress", "json")], stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True, env=env, cwd=REPO,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        for line in proc.stderr:  # the first recorded building, then the run waits for a signal
            ev = arcpro_cli.parse_event(line)
            if ev and ev["event"] == "progress" and ev["stage"] == "buildings":
                break
        proc.send_signal(signal.SIGINT)
        rest = proc.stderr.read()
        assert proc.wait(timeout=120) == 130, rest
    finally:
        if proc.poll() is None:
            proc.kill()
    assert '"event": "interrupted"' in rest and manifest_count(out) in (2, 3)  # stopped before the run's end
