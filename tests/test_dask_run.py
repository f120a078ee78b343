"""The Dask engine on a real ``LocalCluster`` (2 worker processes on loopback): the output equals
the in-process run's, also when a worker process is killed while tasks run."""
from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from arcpro_geo.processing.cli import main

from test_run_common import base_args, inputs, manifest_count, report  # noqa: F401

pytestmark = pytest.mark.timeout(180)
ARGS = ("--formats", "cityjson", "--batch-points", "1")  # one building per task


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=40) as c:
        with distributed.Client(c) as client:
            yield c, client


def test_dask_with_a_worker_killed_equals_in_process(inputs, cluster, tmp_path):
    c, client = cluster
    ref = tmp_path / "ref"
    assert main(base_args(inputs, ref, *ARGS)) == 0
    out = tmp_path / "dask"
    pids = list(client.run(os.getpid).values())
    codes = []
    t = threading.Thread(target=lambda: codes.append(main(base_args(inputs, out, *ARGS, "--scheduler",
                                                                    c.scheduler_address))))
    t.start()
    deadline = time.monotonic() + 60
    while manifest_count(out) < 1 and t.is_alive() and time.monotonic() < deadline:
        time.sleep(0.01)
    killed_at = manifest_count(out)
    os.kill(pids[0], signal.SIGKILL)  # the nanny restarts it; the scheduler reruns its tasks
    t.join(timeout=150)
    assert codes == [0]
    assert 0 < killed_at < len(inputs["ids"]), "the kill must land mid-run"
    assert (out / "programs.jsonl").read_text() == (ref / "programs.jsonl").read_text()
    assert report(out)["counts"] == report(ref)["counts"]
