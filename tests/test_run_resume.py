"""Resume and engine equivalence. A real ``arcpro run`` is interrupted at an exact building with
the ``ARCPRO_FAULT`` test hook (``kill-after:N``: SIGKILL, ``sigint-after:N``: Ctrl-C,
``raise-after:N``: a crash; the manifest fires it right after recording its N-th building), then
rerun: no building is lost or done twice, and the output equals an uninterrupted run's. A
``kill -9`` of a 2-worker pool driver leaves no process of the run alive. A 2-worker process pool
gives the in-process engine's output."""
from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap

import pytest

from arcpro_geo.processing.cli import EXIT_INTERNAL, main
from arcpro_geo.processing.faults import FAULT_ENV, FaultInjected

from test_run_common import REPO, base_args, inputs, manifest_count, read_lines, report  # noqa: F401

pytestmark = pytest.mark.timeout(400)
ARGS = ("--formats", "cityjson,3dtiles", "--batch-points", "2500")  # a few buildings per batch
AFTER = 3  # the sliver (rejected before the model pass) and two predicted buildings


@pytest.fixture(scope="module")
def reference(inputs, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "r"
    assert main(base_args(inputs, out, *ARGS)) == 0
    return out


def _env(fault: str | None) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env.pop(FAULT_ENV, None)
    if fault:
        env[FAULT_ENV] = fault
    return env


def _run_cli(args, fault: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "arcpro_geo.processing", *args], cwd=REPO, env=_env(fault),
                          capture_output=True, text=True, timeout=300)


def _manifest_seqs(run_dir) -> list[int]:
    with sqlite3.connect(f"file:{run_dir / 'manifest.sqlite'}?mode=ro", uri=True) as c:
        return sorted(r[0] for r in c.execute("SELECT seq FROM results"))


def _tree_bytes(folder) -> dict:
    files = {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
    assert "tileset.json" in files and any(k.endswith(".glb") for k in files), sorted(files)
    return files


def _resume_equals_reference(inputs, reference, out, *extra):
    """The same command again: it finishes, records every building exactly once, and its output
    is the uninterrupted run's."""
    assert main(base_args(inputs, out, *ARGS, *extra)) == 0
    assert (out / "programs.jsonl").read_text() == (reference / "programs.jsonl").read_text()
    assert _tree_bytes(out / "3dtiles") == _tree_bytes(reference / "3dtiles")  # every tile and the tileset
    assert report(out)["counts"] == report(reference)["counts"]
    assert report(out)["resumed"] is True
    assert [l["id"] for l in read_lines(out)] == inputs["ids"]  # no building lost
    # a building recorded twice would replace its row under a new sequence number: a gap
    assert _manifest_seqs(out) == list(range(len(inputs["ids"]))), "a building was done twice"


def test_resume_after_kill_9_equals_uninterrupted(inputs, reference, tmp_path):
    out = tmp_path / "killed"
    proc = _run_cli(base_args(inputs, out, *ARGS), f"kill-after:{AFTER}")
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert manifest_count(out) == AFTER
    assert not (out / "report.json").exists() and not (out / "programs.jsonl").exists()
    _resume_equals_reference(inputs, reference, out)


def test_ctrl_c_stops_cleanly_and_resumes(inputs, reference, tmp_path):
    out = tmp_path / "interrupted"
    proc = _run_cli(base_args(inputs, out, *ARGS), f"sigint-after:{AFTER}")
    assert proc.returncode == 130, proc.stderr
    assert "Traceback" not in proc.stderr
    assert f"interrupted: {AFTER} of {len(inputs['ids'])} buildings recorded" in proc.stderr
    assert manifest_count(out) == AFTER  # the rest of the batch in hand is dropped, not half-recorded
    assert not (out / "report.json").exists()
    _resume_equals_reference(inputs, reference, out)


def test_crash_mid_run_resumes(inputs, reference, tmp_path, monkeypatch, capsys):
    out = tmp_path / "crashed"
    monkeypatch.setenv(FAULT_ENV, "raise-after:5")
    assert main(base_args(inputs, out, *ARGS)) == EXIT_INTERNAL  # an unexpected exception: no traceback
    assert f"internal error: {FaultInjected.__name__}" in capsys.readouterr().err
    monkeypatch.delenv(FAULT_ENV)
    assert manifest_count(out) == 5
    _resume_equals_reference(inputs, reference, out)


def test_a_bad_fault_spec_is_a_configuration_error(inputs, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(FAULT_ENV, "kill-at:3")
    assert main(base_args(inputs, tmp_path / "bad", *ARGS)) == 2
    assert f"{FAULT_ENV}='kill-at:3': expected ACTION-after:N" in capsys.readouterr().err


# Runs the driver as its child and becomes the subreaper of everything the driver leaves behind:
# orphans are reparented to it, and os.wait() returns when the last one has exited.
REAPER = textwrap.dedent("""
    import ctypes, json, os, subprocess, sys
    PR_SET_CHILD_SUBREAPER = 36
    if ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
        sys.exit("prctl(PR_SET_CHILD_SUBREAPER) failed")
    driver = subprocess.Popen(json.loads(sys.argv[1]), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, err = driver.communicate()
    orphans = {}
    for pid in os.listdir("/proc"):
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            if ppid == os.getpid():  # cmdline is empty once it has exited (a zombie until reaped)
                with open(f"/proc/{pid}/cmdline", "rb") as f:
                    orphans[pid] = f.read().replace(b"\\0", b" ").decode()
        except (OSError, ValueError, IndexError):
            continue
    print(json.dumps({"code": driver.returncode, "stderr": err.decode(), "orphans": orphans}), flush=True)
    reaped = 0
    while True:
        try:
            os.wait()
        except ChildProcessError:
            break
        reaped += 1
    print(json.dumps({"reaped": reaped}), flush=True)
""")


def test_kill_9_of_a_pool_driver_leaves_no_process_behind_and_resumes(inputs, reference, tmp_path):
    out = tmp_path / "pool-killed"
    cmd = [sys.executable, "-m", "arcpro_geo.processing", *base_args(inputs, out, *ARGS, "--workers", "2")]
    reaper = subprocess.Popen([sys.executable, "-c", REAPER, json.dumps(cmd)], cwd=REPO, env=_env(f"kill-after:{AFTER}"),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = reaper.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        reaper.kill()
        stdout, _ = reaper.communicate()
        pytest.fail(f"processes of the killed run stayed alive: {stdout}")
    assert reaper.returncode == 0, stderr
    first, last = (json.loads(line) for line in stdout.splitlines())
    assert first["code"] == -signal.SIGKILL, first["stderr"]
    assert manifest_count(out) == AFTER
    # the forkserver and the resource tracker outlive the driver (they hold its pipes until it is
    # gone): both were orphaned and reaped here, and nothing of the run is left (os.wait() ended)
    assert last["reaped"] >= len(first["orphans"]) >= 2, first["orphans"]
    _resume_equals_reference(inputs, reference, out, "--workers", "2")


def test_process_pool_equals_in_process(inputs, reference, tmp_path):
    out = tmp_path / "pool"
    assert main(base_args(inputs, out, *ARGS, "--workers", "2")) == 0
    assert (out / "programs.jsonl").read_text() == (reference / "programs.jsonl").read_text()
    assert _tree_bytes(out / "3dtiles") == _tree_bytes(reference / "3dtiles")  # every tile and the tileset
    assert report(out)["counts"] == report(reference)["counts"]
    assert [l["id"] for l in read_lines(out)] == inputs["ids"]


def test_batches_are_bounded_by_points_and_buildings_and_stable_under_resume():
    """Batches close at ``batch_points`` points or ``batch_buildings`` buildings, whichever comes
    first; a resumed run (some buildings done) forms the same boundaries and skips only batches
    whose buildings are all done."""
    from types import SimpleNamespace

    from arcpro_geo.processing.run import _batches

    tiles = [SimpleNamespace(id=f"b{k}", n_points=n) for k, n in enumerate([50, 10, 10, 10, 10, 10, 10, 300, 5, 5])]
    ids = lambda bs: [[t.id for t in b] for b in bs]  # noqa: E731
    assert ids(_batches(tiles, 100, set())) == [[f"b{k}" for k in range(6)], ["b6", "b7"], ["b8", "b9"]]
    capped = ids(_batches(tiles, 100, set(), 3))
    assert capped == [["b0", "b1", "b2"], ["b3", "b4", "b5"], ["b6", "b7"], ["b8", "b9"]]
    # a run resumed with b0-b5 and b8 done: the same boundaries, the finished batch not run again
    assert ids(_batches(tiles, 100, {"b0", "b1", "b2", "b3", "b4", "b5", "b8"}, 3)) == [["b6", "b7"], ["b8", "b9"]]
    assert all(len(b) <= 3 for b in capped)
