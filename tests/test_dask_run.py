"""The Dask engine on a real ``LocalCluster`` (2 worker processes on loopback): the output equals
the in-process run's, also when a worker process is killed while tasks run. The kill happens at an
exact point of the run (right after the driver has recorded its second building), not after a
timer."""
from __future__ import annotations

import os
import signal

import pytest

from arcpro_geo.processing.cli import main
from arcpro_geo.processing.manifest import RunManifest

from test_run_common import base_args, inputs, manifest_count, read_lines, report  # noqa: F401

pytestmark = pytest.mark.timeout(180)
ARGS = ("--formats", "cityjson", "--batch-points", "1")  # one building per task
KILL_AFTER = 2  # the sliver (rejected before the model pass) and the first predicted building


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=40) as c:
        with distributed.Client(c) as client:
            yield c, client


def test_dask_with_a_worker_killed_equals_in_process(inputs, cluster, tmp_path, monkeypatch):
    c, client = cluster
    ref = tmp_path / "ref"
    assert main(base_args(inputs, ref, *ARGS)) == 0
    out = tmp_path / "dask"
    pid_of = client.run(os.getpid)  # worker address -> process id
    killed: list[dict] = []
    record = RunManifest.record

    def record_then_kill(self, result):
        record(self, result)
        if not killed and manifest_count(out) == KILL_AFTER:
            busy = [w for w, keys in client.processing().items() if keys and w in pid_of]
            victim = (busy or sorted(pid_of))[0]
            killed.append({"worker": victim, "busy": bool(busy), "recorded": manifest_count(out)})
            os.kill(pid_of[victim], signal.SIGKILL)  # the nanny restarts it; the scheduler reruns its tasks

    monkeypatch.setattr(RunManifest, "record", record_then_kill)
    assert main(base_args(inputs, out, *ARGS, "--scheduler", c.scheduler_address)) == 0
    assert len(killed) == 1 and 0 < killed[0]["recorded"] < len(inputs["ids"]), "the kill must land mid-run"
    assert (out / "programs.jsonl").read_text() == (ref / "programs.jsonl").read_text()
    assert report(out)["counts"] == report(ref)["counts"]
    assert [l["id"] for l in read_lines(out)] == inputs["ids"]


def test_dask_engine_keeps_to_its_own_client(cluster, monkeypatch):
    """With another client in the process (the fixture's, as a notebook would hold), the engine's
    futures are tracked on the engine's own client loop, and it does not become the default client."""
    distributed = pytest.importorskip("distributed")
    from arcpro_geo.processing import engine as engine_mod

    c, client = cluster
    loops: list = []
    real = distributed.as_completed

    class Spy(real):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            loops.append(self.loop)

    monkeypatch.setattr(distributed, "as_completed", Spy)
    monkeypatch.setattr(engine_mod, "run_batch", lambda batch, spec, opts: [b * 2 for b in batch])
    eng = engine_mod.DaskEngine(spec=None, opts=None, address=c.scheduler_address)
    try:
        assert distributed.default_client() is client
        assert eng.client.loop is not client.loop  # the situation the binding matters in
        got = dict(eng.map([[1], [2, 3], [4]]))
        assert got == {0: [2], 1: [4, 6], 2: [8]}
        assert loops and all(loop is eng.client.loop for loop in loops)
    finally:
        eng.close()
