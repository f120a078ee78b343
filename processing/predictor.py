"""The pipeline's view of the model: a small ``Predictor`` protocol, and loading one by path.

The run does not care which model it runs: anything with ``predict(points, ground_z=None)`` and a
``model_id``/``model_hash`` will do. The real one comes from ``arcpro_geo.model`` (the only package
that imports torch). A ``PredictorSpec`` (path + hash + decoding) is what travels to worker
processes and Dask workers; :func:`get_predictor` loads each spec once per process and keeps it in
a module-level cache, so a worker loads its model once however many batches it runs.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from arcpro_geo.dsl import Program
from arcpro_geo.resources import default_weights

DEFAULT_CHECKPOINT = default_weights()


class ModelLoadError(Exception):
    """The checkpoint is missing, unreadable or made for another grammar. ``setup`` is True when
    no model was named and the shipped one is not installed (a configuration problem)."""

    def __init__(self, message: str, setup: bool = False):
        super().__init__(message)
        self.setup = setup


@runtime_checkable
class Predictor(Protocol):
    model_id: str
    model_hash: str

    def predict(self, points: Sequence[np.ndarray], ground_z: Sequence[float] | None = None) -> list[Program]:
        """One program per (N_i, 3) point array, in the arrays' own coordinates."""


@dataclass(frozen=True)
class Predicted:
    """A program and what the repair changed in it (``arcpro_geo.dsl.Repair`` dicts)."""

    program: Program
    repairs: tuple[dict, ...] = ()


def predict_with_repairs(predictor, points, ground_z, footprints=None) -> list[Predicted]:
    """Call ``predictor``: its optional ``predict_with_repairs`` when it has one (the shipped model
    says what its repair step changed), else plain ``predict`` (nothing known about repairs).
    ``footprints`` (rings in the points' frame) reach predictors that read them
    (``uses_footprints``); others never see them."""
    fn = getattr(predictor, "predict_with_repairs", None)
    if fn is not None:
        if footprints is not None and getattr(predictor, "uses_footprints", False):
            return list(fn(points, ground_z, footprints=footprints))
        return list(fn(points, ground_z))
    return [Predicted(p) for p in predictor.predict(points, ground_z=ground_z)]


@dataclass(frozen=True)
class PredictorSpec:
    """How to build a predictor in any process: checkpoint path, its content hash, decoding."""

    path: str
    model_hash: str
    device: str = "cpu"
    decoding: str = "greedy"
    beam_size: int = 4
    seed: int = 0
    candidates: int = 1
    refine: bool = False

    @property
    def model_id(self) -> str:
        return f"{Path(self.path).stem}-{self.model_hash[:12]}"


def file_hash(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def resolve_spec(path: str | None, device: str = "cpu", decoding: str = "greedy", beam_size: int = 4,
                 seed: int = 0, candidates: int = 1, refine: bool = False) -> PredictorSpec:
    """Check the checkpoint up front (exists, readable, a known grammar) without loading weights."""
    if path is None:
        if not DEFAULT_CHECKPOINT.is_file():
            raise ModelLoadError(f"no --model given and the shipped default checkpoint is missing ({DEFAULT_CHECKPOINT}); "
                                 "pass --model PATH to a checkpoint made by 'arcpro train'", setup=True)
        path = str(DEFAULT_CHECKPOINT)
    p = Path(path)
    if not p.is_file():
        raise ModelLoadError(f"model checkpoint not found: {p}")
    from arcpro_geo.model.checkpoint import CheckpointError, grammar_of, read_metadata

    try:
        grammar_of(read_metadata(p), p)
    except CheckpointError as e:
        raise ModelLoadError(str(e)) from e
    return PredictorSpec(str(p.resolve()), file_hash(p), device, decoding, beam_size, seed, candidates, refine)


_CACHE: dict[tuple, Predictor] = {}


def get_predictor(spec: PredictorSpec) -> Predictor:
    """The predictor of ``spec``, loaded once per process (cache keyed by path, hash, decoding)."""
    key = (spec.path, spec.model_hash, spec.device, spec.decoding, spec.beam_size, spec.seed, spec.candidates, spec.refine)
    if key not in _CACHE:
        _CACHE[key] = _load(spec)
    return _CACHE[key]


def _load(spec: PredictorSpec) -> Predictor:
    """Load the checkpoint of ``spec``, refusing a file whose content is not the one the driver
    resolved (a worker of a multi-machine cluster reads the checkpoint at the same path: another
    version there must stop the run, not give other programs silently)."""
    from arcpro_geo.model import Predictor as ModelPredictor

    try:
        here = file_hash(spec.path)
    except OSError as e:
        raise ModelLoadError(f"model checkpoint {spec.path} cannot be read on this machine ({e}); every worker "
                             "needs it at the same path (see docs/run.md, 'A cluster of machines')") from e
    if here != spec.model_hash:
        raise ModelLoadError(f"model checkpoint {spec.path} on this machine (sha256 {here[:12]}) is not the one the "
                             f"run resolved (sha256 {spec.model_hash[:12]}): give every worker the same file")
    return _Wrapped(ModelPredictor.load(spec.path, device=spec.device), spec)


class _Wrapped:
    """Adapts ``arcpro_geo.model.Predictor`` to the protocol: the decoding strategy and the
    model ids come from the spec."""

    def __init__(self, inner, spec: PredictorSpec):
        from arcpro_geo.model.decode import Strategy

        self.inner, self.model_hash, self.model_id = inner, spec.model_hash, spec.model_id
        self.refine = spec.refine
        self.strategy = Strategy(kind=spec.decoding, beam_size=spec.beam_size, seed=spec.seed,
                                 candidates=spec.candidates)

    def predict(self, points, ground_z=None):
        return [p.program for p in self.predict_with_repairs(points, ground_z)]

    @property
    def uses_footprints(self) -> bool:
        return bool(getattr(self.inner, "uses_footprints", False))

    @property
    def min_points(self) -> int:
        """The fewest points the model accepts for one building."""
        return int(getattr(self.inner, "min_points", 1))

    def predict_with_repairs(self, points, ground_z=None, footprints=None) -> list[Predicted]:
        preds = self.inner.predict_detailed(list(points), ground_z=ground_z, strategy=self.strategy, refine=self.refine,
                                            footprints=footprints)
        return [Predicted(p.program, tuple(r.to_dict() for r in p.repairs)) for p in preds]


def make_tiny_checkpoint(path, seed: int = 0) -> str:
    """Save a randomly initialised ``tiny`` model with the model package's checkpoint API (tests,
    benchmarks and machinery checks: it runs the real predictor code path, with random output).
    The weights come from ``seed`` (the global torch RNG is left as it was), so every test
    session sees the same model, and every run with the saved file is reproducible."""
    import torch

    from arcpro_geo.model.checkpoint import build_metadata, save_checkpoint
    from arcpro_geo.model.config import model_config
    from arcpro_geo.model.net import ArcProModel

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = ArcProModel(model_config("tiny")).eval()
    save_checkpoint(path, model, build_metadata(model, step=0, note="random initialisation (tests)"))
    return os.fspath(path)
