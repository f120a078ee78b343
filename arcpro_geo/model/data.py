"""Training data: synthetic samples -> normalised, tokenised examples -> batches.

Samples are synthesised online by a generator ``make_sample(seed, cfg) -> Sample(program, points,
mode, seed)`` (``arcpro_geo.synth`` by default; points and program in world metres). Batch ``i`` of
a run is a pure function of ``(run seed, i)``: sample ``j`` of batch ``i`` uses the seed
``SeedSequence([run_seed, i, j, attempt])`` (31 bits), so the data stream is the same for any
number of DataLoader workers and ``--resume`` continues it exactly. Validation seeds are
``2**31 + k``, a range training seeds never reach.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from arcpro_geo.dsl import GRAMMAR, Grammar, GrammarFSM, Normalization, Program, ProgramError, canonicalize, encode

from .config import ModelConfig
from .encoder import collate_voxels, voxelize
from .footprint import collate_footprints
from .net import teacher_states

VAL_SEED_BASE = 2 ** 31
MAX_ATTEMPTS = 16


@dataclass(frozen=True)
class Example:
    tokens: np.ndarray            # (L,) int64, BOS ... EOS
    coords: np.ndarray            # (V, 3) voxel coordinates
    feats: np.ndarray             # (V, F) voxel features
    program_unit: Program         # target program in the unit frame (before quantisation)
    norm: Normalization
    seed: int
    footprint: np.ndarray | None = None  # (V, 2) CCW ring in the unit frame (footprint_tokens models)


def subsample(points: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` points, chosen deterministically from the cloud's size alone."""
    if len(points) <= max_points:
        return points
    idx = np.random.default_rng(len(points)).choice(len(points), max_points, replace=False)
    return points[np.sort(idx)]


def prepare_points(points: np.ndarray, cfg: ModelConfig, ground_z: float | None = None
                   ) -> tuple[Normalization, np.ndarray, np.ndarray]:
    """World points -> (normalisation, voxel coords, voxel features). With ``cfg.ground_in_frame``
    a known ``ground_z`` is inside the frame (airborne clouds hold roofs, not the ground)."""
    pts = subsample(np.asarray(points, dtype=np.float64), cfg.max_points)
    norm = Normalization.from_points(pts, canonical_frame=cfg.canonical_frame,
                                     ground_z=ground_z if cfg.ground_in_frame else None)
    coords, feats = voxelize(norm.points_to_unit(pts), cfg.voxel_resolution)
    return norm, coords, feats


def footprint_to_unit(ring, norm: Normalization) -> np.ndarray:
    """A world-frame footprint ring (V, 2) in the points' unit frame."""
    xy = np.asarray(ring, dtype=np.float64)
    return norm.points_to_unit(np.column_stack([xy, np.full(len(xy), norm.center[2])]))[:, :2].astype(np.float64)


def make_example(program: Program, points: np.ndarray, cfg: ModelConfig, grammar: Grammar = GRAMMAR, seed: int = -1,
                 footprint=None) -> Example | None:
    """Normalise, canonicalise and tokenise one sample; None if it exceeds the grammar limits.
    ``footprint`` (a world-frame ring) is kept only for models with ``footprint_tokens``."""
    if len(program.layers) > grammar.max_layers or any(len(l.contour) > grammar.max_vertices for l in program.layers):
        return None
    norm, coords, feats = prepare_points(points, cfg, program.ground_z)
    unit = canonicalize(norm.program_to_unit(program))
    try:
        tokens = np.asarray(encode(unit, grammar), dtype=np.int64)
    except ProgramError:
        return None
    fp = footprint_to_unit(footprint, norm) if footprint is not None and cfg.footprint_tokens else None
    return Example(tokens, coords, feats, unit, norm, seed, fp)


def collate(examples: list[Example], grammar: Grammar = GRAMMAR, fsm: GrammarFSM | None = None) -> dict:
    """Examples -> a batch: voxels, input tokens (B, T), grammar states (B, T, 3), targets (B, T)."""
    fsm = fsm or GrammarFSM(grammar)
    L = max(len(e.tokens) for e in examples)
    seq = np.full((len(examples), L), grammar.pad, dtype=np.int64)
    for i, e in enumerate(examples):
        seq[i, :len(e.tokens)] = e.tokens
    inputs, targets = seq[:, :-1], seq[:, 1:]
    coords, feats = collate_voxels([(e.coords, e.feats) for e in examples])
    batch = {
        "coords": coords, "feats": feats, "batch_size": len(examples),
        "tokens": torch.from_numpy(np.ascontiguousarray(inputs)),
        "state": torch.from_numpy(teacher_states(inputs, fsm)),
        "targets": torch.from_numpy(np.ascontiguousarray(targets)),
    }
    fp = collate_footprints([e.footprint for e in examples])
    if fp is not None:
        batch["fp_feats"], batch["fp_mask"] = fp
    return batch


def batch_to(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}


def resolve_generator(path: str, synth_kwargs: dict) -> tuple[Callable, object]:
    """``"module:function"`` -> (make_sample, its config built from ``synth_kwargs``).

    The config class is the module's ``SynthConfig`` when it has one (else the dict is passed)."""
    if ":" not in path:
        raise ValueError(f"generator must be 'module:function', got {path!r}")
    mod_name, fn_name = path.split(":", 1)
    try:
        mod = importlib.import_module(mod_name)
        fn = getattr(mod, fn_name)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"cannot load the sample generator {path!r}: {e}") from e
    cfg_cls = getattr(mod, "GENERATOR_CONFIG", None) or getattr(mod, "SynthConfig", None)
    as_tuple = lambda v: tuple(as_tuple(x) for x in v) if isinstance(v, list) else v  # TOML arrays
    synth_kwargs = {k: as_tuple(v) for k, v in synth_kwargs.items()}
    try:
        cfg = cfg_cls(**synth_kwargs) if cfg_cls is not None else dict(synth_kwargs)
    except TypeError as e:
        raise ValueError(f"[train.synth] options do not fit {mod_name}.SynthConfig: {e}") from e
    return fn, cfg


def sample_seed(run_seed: int, step: int, j: int, attempt: int) -> int:
    return int(np.random.SeedSequence([run_seed, step, j, attempt]).generate_state(1, np.uint32)[0] & 0x7FFFFFFF)


class SynthBatches(torch.utils.data.Dataset):
    """Map-style dataset whose item ``i`` is the whole batch of training step ``i``."""

    def __init__(self, generator: str, synth_kwargs: dict, cfg: ModelConfig, batch_size: int, run_seed: int,
                 grammar: Grammar = GRAMMAR, length: int = 10 ** 9, footprint_dropout: float = 0.0):
        self.generator, self.synth_kwargs = generator, dict(synth_kwargs)
        self.footprint_dropout = float(footprint_dropout)
        self.cfg, self.batch_size, self.run_seed, self.grammar, self.length = cfg, batch_size, run_seed, grammar, length
        self._fn = None

    def __len__(self) -> int:
        return self.length

    def _make(self):
        if self._fn is None:  # resolved lazily, once per worker process
            self._fn, self._synth_cfg = resolve_generator(self.generator, self.synth_kwargs)
            self._fsm = GrammarFSM(self.grammar)
        return self._fn

    def example(self, seed: int) -> Example | None:
        s = self._make()(seed, self._synth_cfg)
        footprint = None
        if self.cfg.footprint_tokens:
            # a second stream of the same seed: whether the footprint is shown, and its survey errors
            rng = np.random.default_rng([seed, 0xF007])
            if rng.random() >= self.footprint_dropout:
                footprint = getattr(s, "footprint", None)
                if footprint is None:
                    from arcpro_geo.synth.cadastre import cadastral_footprint

                    footprint = cadastral_footprint(s.program, rng, self.grammar.max_vertices)
        return make_example(s.program, s.points, self.cfg, self.grammar, seed, footprint)

    def __getitem__(self, step: int) -> dict:
        """The batch of ``step``. A seed whose sample exceeds the grammar limits, or whose generator
        raises, is replaced by the next attempt's seed (still a function of the step); the errors
        are counted in ``batch["generator_errors"]`` (with the first message) so the training log
        shows them instead of a crash hours into a run."""
        examples, errors, first = [], 0, None
        for j in range(self.batch_size):
            for attempt in range(MAX_ATTEMPTS):
                seed = sample_seed(self.run_seed, step, j, attempt)
                try:
                    e = self.example(seed)
                except Exception as exc:  # a generator bug on one seed must not end the run
                    errors += 1
                    first = first or f"seed {seed}: {type(exc).__name__}: {exc}"
                    continue
                if e is not None:
                    examples.append(e)
                    break
            else:
                raise RuntimeError(f"{MAX_ATTEMPTS} samples in a row exceed the grammar limits or fail (step {step}, "
                                   f"item {j}; {first or 'no error'})")
        batch = collate(examples, self.grammar, self._fsm)
        batch["step"] = step
        batch["generator_errors"] = (errors, first)
        return batch

    def validation_examples(self, n: int) -> list[Example]:
        """The fixed validation set: the first ``n`` usable samples of seeds ``2**31 + k`` (a seed
        whose generator raises is not usable either)."""
        out, k, first = [], 0, None
        while len(out) < n:
            if k > 4 * n + 100:
                raise RuntimeError(f"validation seeds keep exceeding the grammar limits or failing ({first})")
            try:
                e = self.example(VAL_SEED_BASE + k)
            except Exception as exc:  # same rule as the training stream
                first = first or f"seed {VAL_SEED_BASE + k}: {type(exc).__name__}: {exc}"
                e = None
            k += 1
            if e is not None:
                out.append(e)
        return out


class StepSampler(torch.utils.data.Sampler):
    """Yields step indices ``start, start + 1, ..., end - 1`` (the data stream position)."""

    def __init__(self, start: int, end: int):
        self.start, self.end = start, end

    def __iter__(self):
        return iter(range(self.start, self.end))

    def __len__(self) -> int:
        return max(0, self.end - self.start)


def _worker_init(_):
    """Synthesis workers leave SIGINT/SIGTERM to the training process: a Ctrl-C or a ``kill`` of
    the process group must reach only the loop, which checkpoints and then shuts its workers down
    (a worker killed first would crash the loop before its checkpoint)."""
    import signal

    torch.set_num_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def make_loader(ds: SynthBatches, start: int, end: int, num_workers: int) -> torch.utils.data.DataLoader:
    kw = dict(num_workers=num_workers, worker_init_fn=_worker_init, prefetch_factor=4, persistent_workers=False) if num_workers > 0 else {}
    return torch.utils.data.DataLoader(ds, batch_size=None, sampler=StepSampler(start, end), **kw)
