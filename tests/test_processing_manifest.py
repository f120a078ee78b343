"""Run manifest: atomic records, resume after kill -9 equals an uninterrupted run, and the
``ARCPRO_FAULT`` test hook that interrupts a run right after its N-th record."""
import os
import signal
import subprocess
import sys
import textwrap

import pytest

from arcpro_geo.processing.faults import FAULT_ENV, Fault, FaultSpecError, fault_from_env, parse_fault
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
    import sys
    sys.path.insert(0, {tests!r})
    from test_processing_manifest import IDS, result_for
    from arcpro_geo.processing.manifest import RunManifest
    m = RunManifest.open({run!r}, "cfg1", IDS)
    for bid in IDS:
        if not m.is_done(bid):
            m.record(result_for(bid))
""")


def run_worker(run_dir, fault: str | None = None) -> subprocess.CompletedProcess:
    """The worker in a fresh process; ``fault`` is an ARCPRO_FAULT value (the manifest fires it
    right after recording that many buildings)."""
    code = WORKER.format(tests=os.path.dirname(__file__), run=str(run_dir))
    env = {k: v for k, v in os.environ.items() if k != FAULT_ENV}
    if fault:
        env[FAULT_ENV] = fault
    # Ctrl-C's default disposition even where this test runs with SIGINT ignored (a background job):
    # Python then installs its KeyboardInterrupt handler, as in a terminal
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120,
                          preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def seqs(run_dir) -> list[int]:
    with RunManifest.open(run_dir, "cfg1", IDS) as m:
        return sorted(r[0] for r in m._conn.execute("SELECT seq FROM results"))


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
    assert run_worker(ref).returncode == 0
    run = tmp_path / "run"
    killed = run_worker(run, "kill-after:10")
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    with RunManifest.open(run, "cfg1", IDS) as m:
        assert len(m.done_ids()) == 10  # exactly what was committed before the kill
    assert run_worker(run).returncode == 0  # the same command again
    with RunManifest.open(run, "cfg1", IDS) as a, RunManifest.open(ref, "cfg1", IDS) as b:
        got, want = [r.to_json() for r in a.results()], [r.to_json() for r in b.results()]
    assert got == want and len(got) == len(IDS)
    assert seqs(run) == list(range(len(IDS))), "a building was recorded twice"


@pytest.mark.parametrize("fault, code, message", [
    ("sigint-after:4", -signal.SIGINT, "KeyboardInterrupt"),  # Python re-raises an uncaught Ctrl-C as SIGINT
    ("raise-after:4", 1, "FaultInjected: ARCPRO_FAULT=raise-after:4: injected crash after 4 recorded buildings"),
])
def test_sigint_and_crash_faults_fire_after_the_nth_record(tmp_path, fault, code, message):
    proc = run_worker(tmp_path, fault)
    assert proc.returncode == code and message in proc.stderr, proc.stderr
    with RunManifest.open(tmp_path, "cfg1", IDS) as m:
        assert sorted(m.done_ids()) == IDS[:4]


@pytest.mark.parametrize("spec", ["kill-after:0", "kill-at:3", "boom-after:2", "kill-after:x", "kill"])
def test_a_bad_fault_spec_is_refused(tmp_path, monkeypatch, spec):
    monkeypatch.setenv(FAULT_ENV, spec)
    with pytest.raises(FaultSpecError, match="expected ACTION-after:N"):
        RunManifest.open(tmp_path, "cfg1", IDS)
    assert not (tmp_path / "manifest.sqlite").exists()


def test_fault_spec_parsing():
    assert parse_fault("kill-after:3") == Fault("kill", 3)
    assert parse_fault(" sigint-after:12 ") == Fault("sigint", 12)
    assert fault_from_env({}) is None and fault_from_env({FAULT_ENV: ""}) is None
    assert fault_from_env({FAULT_ENV: "raise-after:1"}) == Fault("raise", 1)
