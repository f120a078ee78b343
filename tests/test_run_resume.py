"""Resume and engine equivalence: a real ``arcpro run`` killed with SIGKILL (and one stopped with
Ctrl-C) mid-run and rerun gives the same programs.jsonl and counts as an uninterrupted run; a
2-worker process pool gives the same output as the in-process engine."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from arcpro_geo.processing.cli import main

from test_run_common import REPO, base_args, inputs, manifest_count, read_lines, report  # noqa: F401

pytestmark = pytest.mark.timeout(400)
ARGS = ("--formats", "cityjson", "--batch-points", "2500")  # a few buildings per batch


@pytest.fixture(scope="module")
def reference(inputs, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "r"
    assert main(base_args(inputs, out, *ARGS)) == 0
    return out


def _start(inputs, out):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    args = base_args(inputs, out, *ARGS)
    return subprocess.Popen([sys.executable, "-m", "arcpro_geo.processing", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _interrupt_mid_run(inputs, out, sig) -> tuple[int, int]:
    proc = _start(inputs, out)
    deadline = time.monotonic() + 120
    while manifest_count(out) < 1 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(sig)
    proc.communicate(timeout=120)
    return proc.returncode, manifest_count(out)


def _same_as(reference, out):
    assert (out / "programs.jsonl").read_text() == (reference / "programs.jsonl").read_text()
    assert report(out)["counts"] == report(reference)["counts"]


def test_resume_after_kill_9_equals_uninterrupted(inputs, reference, tmp_path):
    out = tmp_path / "killed"
    code, recorded = _interrupt_mid_run(inputs, out, signal.SIGKILL)
    assert code == -signal.SIGKILL
    assert 0 < recorded < len(inputs["ids"]), "the kill must land mid-run"
    assert not (out / "report.json").exists()
    assert main(base_args(inputs, out, *ARGS)) == 0  # the same command again
    _same_as(reference, out)
    assert report(out)["resumed"] is True


def test_ctrl_c_stops_cleanly_and_resumes(inputs, reference, tmp_path):
    out = tmp_path / "interrupted"
    code, recorded = _interrupt_mid_run(inputs, out, signal.SIGINT)
    assert code == 130 and 0 < recorded < len(inputs["ids"])
    assert main(base_args(inputs, out, *ARGS)) == 0  # the same command again
    _same_as(reference, out)


def test_process_pool_equals_in_process(inputs, reference, tmp_path):
    out = tmp_path / "pool"
    assert main(base_args(inputs, out, *ARGS, "--workers", "2")) == 0
    _same_as(reference, out)
    assert [l["id"] for l in read_lines(out)] == inputs["ids"]
