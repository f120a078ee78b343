"""Run manifest: atomic records, resume after kill -9 equals an uninterrupted run."""
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from arcpro_geo.processing.manifest import ManifestMismatchError, RunManifest
from arcpro_geo.processing.results import BuildingResult

IDS = [f"b{i:03d}" for i in range(60)]


def result_for(bid: str) -> BuildingResult:
    """A deterministic result per id (what a real run would compute)."""
    k = int(bid[1:])
    if k % 7 == 0:
        return BuildingResult(bid, "skipped", "too_few_points", "tiling", f"{k} points")
    prog = {"ground_z": 0.5, "layers": [{"name": "L1", "parent": None, "h": 3.0 + k,
                                         "contour": [[0, 0], [10, 0], [10, 8], [0, 8]]}]}
    return BuildingResult(bid, "ok", None, "predict", None, prog, {"predict": 0.01})


WORKER = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {tests!r})
    from test_processing_manifest import IDS, result_for
    from arcpro_geo.processing.manifest import RunManifest
    m = RunManifest.open({run!r}, "cfg1", IDS)
    for bid in IDS:
        if not m.is_done(bid):
            m.record(result_for(bid))
            time.sleep({delay})
""")


def run_worker(run_dir, delay: float) -> subprocess.Popen:
    import os

    code = WORKER.format(tests=os.path.dirname(__file__), run=str(run_dir), delay=delay)
    return subprocess.Popen([sys.executable, "-c", code])


def test_record_reopen_order_and_duplicates(tmp_path):
    with RunManifest.open(tmp_path, "cfg1", IDS) as m:
        for bid in reversed(IDS[:5]):
            m.record(result_for(bid))
        m.record(result_for("b002").to_dict())  # re-recording replaces, never duplicates
        assert m.is_done("b003") and not m.is_done("b010")
    with RunManifest.open(tmp_path, "cfg1", IDS) as m:
        assert [r.id for r in m.results()] == IDS[:5]
        assert m.counts() == {"ok": 4, "skipped": 1}
        assert list(m.results())[0] == result_for("b000")


def test_other_config_or_footprints_refused(tmp_path):
    RunManifest.open(tmp_path, "cfg1", IDS).close()
    with pytest.raises(ManifestMismatchError, match="configuration cfg1, not cfg2"):
        RunManifest.open(tmp_path, "cfg2", IDS)
    with pytest.raises(ManifestMismatchError, match="footprints differ"):
        RunManifest.open(tmp_path, "cfg1", IDS[:-1])


def test_result_validation():
    with pytest.raises(ValueError, match="status must be one of"):
        BuildingResult("a", "great")
    with pytest.raises(ValueError, match="needs a reason code"):
        BuildingResult("a", "failed")


def test_resume_after_kill_equals_uninterrupted_run(tmp_path):
    ref = tmp_path / "ref"
    assert run_worker(ref, 0.0).wait(timeout=120) == 0
    run = tmp_path / "run"
    p = run_worker(run, 0.02)
    deadline = time.time() + 60
    while time.time() < deadline:
        time.sleep(0.05)
        try:
            with RunManifest.open(run, "cfg1") as m:
                if len(m.done_ids()) >= 10:
                    break
        except Exception:  # the manifest may not exist yet
            continue
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    with RunManifest.open(run, "cfg1", IDS) as m:
        partial = len(m.done_ids())
    assert 10 <= partial < len(IDS)  # really interrupted mid-run
    assert run_worker(run, 0.0).wait(timeout=120) == 0  # the same command again
    with RunManifest.open(run, "cfg1", IDS) as a, RunManifest.open(ref, "cfg1", IDS) as b:
        got, want = [r.to_json() for r in a.results()], [r.to_json() for r in b.results()]
    assert got == want and len(got) == len(IDS)
