"""What every worker of an engine starts with: one torch intra-op thread unless ``OMP_NUM_THREADS``
says otherwise (extra threads spin against other jobs on a busy machine; an in-process run gives
the caller's thread count back when it ends), and exactly the checkpoint the driver resolved."""
from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from arcpro_geo.processing import engine as engine_mod  # noqa: E402


@pytest.fixture
def recorded(monkeypatch):
    seen: list[int] = []
    monkeypatch.setattr(engine_mod, "get_predictor", lambda spec: None)
    monkeypatch.setattr(engine_mod, "run_batch", lambda batch, spec, opts: seen.append(torch.get_num_threads()) or batch)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield seen
    torch.set_num_threads(before)


def test_in_process_runs_on_one_thread_and_restores(recorded, monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    eng = engine_mod.InProcessEngine(spec=None, opts=None)
    assert list(eng.map([[1], [2]])) == [(0, [1]), (1, [2])]
    eng.close()
    assert recorded == [1, 1]
    assert torch.get_num_threads() == 2


def test_omp_num_threads_is_respected(recorded, monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    eng = engine_mod.InProcessEngine(spec=None, opts=None)
    list(eng.map([[1]]))
    eng.close()
    assert recorded == [2]
    assert torch.get_num_threads() == 2


def test_pool_workers_get_one_thread(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    seen = {}
    monkeypatch.setattr(engine_mod, "ProcessPoolExecutor", lambda **kw: seen.update(kw) or None)
    engine_mod.PoolEngine(spec=None, opts=None, workers=2)
    assert seen["initargs"][1] == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    engine_mod.PoolEngine(spec=None, opts=None, workers=2)
    assert seen["initargs"][1] == 3


def test_a_worker_refuses_a_checkpoint_that_is_not_the_drivers(tmp_path):
    """Workers load the checkpoint by path (on a cluster: their own copy); one whose content is not
    the file the driver resolved stops the run with a clear error instead of other programs."""
    import dataclasses

    from arcpro_geo.processing.predictor import ModelLoadError, _load, make_tiny_checkpoint, resolve_spec

    path = make_tiny_checkpoint(tmp_path / "m.safetensors", seed=0)
    spec = resolve_spec(path)
    assert _load(spec).model_hash == spec.model_hash
    make_tiny_checkpoint(path, seed=1)  # another model at the same path
    with pytest.raises(ModelLoadError, match="is not the one the run resolved"):
        _load(spec)
    with pytest.raises(ModelLoadError, match="cannot be read on this machine"):
        _load(dataclasses.replace(spec, path=str(tmp_path / "missing.safetensors")))
