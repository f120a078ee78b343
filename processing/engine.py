"""Engines: where batches of buildings run. In-process, a local process pool, or a Dask cluster.

All three take an iterator of batches (lists of ``BuildingTile``) and yield, as they complete,
``(batch index, results)``; the driver records results in the manifest as they stream back, so a
crash loses at most the batches in flight. Work is submitted with a bounded window (a few batches
per worker), so the driver never holds the whole city's points. Each worker process loads its model
once (pool: in the initializer; Dask: the per-process cache in :mod:`.predictor`).

Batches are pure functions of their buildings: Dask may rerun a batch on another worker when one
dies, and the result is the same.

Pool workers die with their driver: each watches the driver process (a pidfd) and exits the moment
it is gone, so a ``kill -9`` of the driver leaves no worker, forkserver or resource tracker
behind (an idle worker would otherwise wait forever on its call queue, and keep the forkserver and
the resource tracker alive with it).
"""
from __future__ import annotations

import logging
import os
import select
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Iterable, Iterator

from .modelpass import PassOptions, run_batch
from .predictor import PredictorSpec, get_predictor

log = logging.getLogger(__name__)

WINDOW_PER_WORKER = 2

#: Imported once by the pool's forkserver, before it forks the workers: each worker then starts with
#: torch and the model pass already imported (copy-on-write pages shared between workers) instead of
#: importing them itself. Only modules that start no threads on import: a fork copies no threads.
FORKSERVER_PRELOAD = ("torch", "arcpro_geo.model", "arcpro_geo.processing.modelpass")


def _one_torch_thread() -> int | None:
    """Set torch to one intra-op thread unless ``OMP_NUM_THREADS`` says otherwise; returns the
    count to restore (None when nothing was changed).

    The model pass batches few buildings and most of a building's time is single-threaded
    geometry, so extra torch threads gain little on an idle machine; on a busy one (another job,
    a training run) their spinning barriers make the prediction many times slower (Delft with one
    core busy: 80 s of prediction with 2 threads, 3 s with one)."""
    if os.environ.get("OMP_NUM_THREADS"):
        return None
    try:
        import torch
    except ImportError:
        return None
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    return before


class InProcessEngine:
    name = "in-process"

    def __init__(self, spec: PredictorSpec, opts: PassOptions):
        self.spec, self.opts = spec, opts
        self._threads_before = _one_torch_thread()
        get_predictor(spec)

    def map(self, batches: Iterable[list]) -> Iterator[tuple[int, list]]:
        for i, batch in enumerate(batches):
            yield i, run_batch(batch, self.spec, self.opts)

    def close(self, cancel: bool = False) -> None:
        if self._threads_before is not None:
            import torch

            torch.set_num_threads(self._threads_before)
            self._threads_before = None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _exit_with_driver(driver_pid: int) -> None:
    """Exit this process as soon as ``driver_pid`` has exited. The driver is not the parent of a
    forkserver's workers, so the parent-death signal would not do; a pidfd turns readable when the
    process exits (Linux >= 5.3), else the pid is checked twice a second."""
    try:
        fd = os.pidfd_open(driver_pid)
    except ProcessLookupError:
        os._exit(1)
    except (AttributeError, OSError):
        fd = None

    def watch() -> None:
        if fd is not None:
            select.select([fd], [], [])
        else:
            while _pid_alive(driver_pid):
                time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="arcpro-driver-watch", daemon=True).start()


def _init_worker(spec: PredictorSpec, threads: int, driver_pid: int) -> None:
    """Pool worker start: the worker exits with its driver, Ctrl-C is the driver's business (it
    stops cleanly and shuts the pool down), one torch thread each (unless ``OMP_NUM_THREADS`` is set), and the
    model is loaded once."""
    _exit_with_driver(driver_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)
    try:  # torch may already be loaded (a forkserver that imported it): the variables alone come too late
        import torch

        torch.set_num_threads(threads)
    except ImportError:
        pass
    get_predictor(spec)


class PoolEngine:
    name = "process-pool"

    def __init__(self, spec: PredictorSpec, opts: PassOptions, workers: int):
        import multiprocessing

        self.spec, self.opts, self.workers = spec, opts, workers
        method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
        ctx = multiprocessing.get_context(method)
        if method == "forkserver" and os.environ.get("ARCPRO_FORKSERVER_PRELOAD", "1") != "0":
            ctx.set_forkserver_preload(["__main__", *FORKSERVER_PRELOAD])  # no effect once the forkserver runs
        # one torch thread per worker (see _one_torch_thread) unless OMP_NUM_THREADS says otherwise
        env = os.environ.get("OMP_NUM_THREADS", "")
        threads = int(env) if env.isdigit() and int(env) > 0 else 1
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                        initializer=_init_worker, initargs=(spec, threads, os.getpid()))

    def map(self, batches: Iterable[list]) -> Iterator[tuple[int, list]]:
        pending: dict = {}
        it = iter(enumerate(batches))
        exhausted = False
        while True:
            while not exhausted and len(pending) < WINDOW_PER_WORKER * self.workers:
                nxt = next(it, None)
                if nxt is None:
                    exhausted = True
                    break
                pending[self.pool.submit(run_batch, nxt[1], self.spec, self.opts)] = nxt[0]
            if not pending:
                return
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield pending.pop(fut), fut.result()

    def close(self, cancel: bool = False) -> None:
        self.pool.shutdown(wait=True, cancel_futures=cancel)


class DaskEngine:
    """Batches as tasks on a Dask distributed cluster (``--scheduler tcp://HOST:PORT``)."""

    name = "dask"

    def __init__(self, spec: PredictorSpec, opts: PassOptions, address: str, timeout_s: float = 30.0):
        from distributed import Client

        self.spec, self.opts = spec, opts
        try:
            # not the process's default client: a caller may hold one of its own (a notebook, a test)
            self.client = Client(address, timeout=timeout_s, set_as_default=False)
        except OSError as e:
            raise ConnectionError(f"cannot reach the Dask scheduler at {address}: {e}") from e
        self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))

    def map(self, batches: Iterable[list]) -> Iterator[tuple[int, list]]:
        from distributed import as_completed

        it = iter(enumerate(batches))
        index: dict = {}
        window = WINDOW_PER_WORKER * max(self.workers, 1)

        def submit_next() -> bool:
            nxt = next(it, None)
            if nxt is None:
                return False
            fut = self.client.submit(run_batch, nxt[1], self.spec, self.opts, pure=False, retries=2)
            index[fut.key] = nxt[0]
            ac.add(fut)
            return True

        # bound to this engine's client: without a loop, as_completed takes the default client's,
        # and a future awaited on another client's loop fails ("bound to a different event loop")
        ac = as_completed(loop=self.client.loop)
        for _ in range(window):
            if not submit_next():
                break
        for fut in ac:
            results = fut.result()
            i = index.pop(fut.key)
            fut.release()
            submit_next()
            yield i, results

    def close(self, cancel: bool = False) -> None:
        self.client.close()


def make_engine(spec: PredictorSpec, opts: PassOptions, workers: int = 1, scheduler: str | None = None):
    if scheduler:
        return DaskEngine(spec, opts, scheduler)
    if workers > 1:
        return PoolEngine(spec, opts, workers)
    return InProcessEngine(spec, opts)
