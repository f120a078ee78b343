"""A tiny, fast building generator for the model tests (independent of arcpro_geo.synth).

Same interface as ``arcpro_geo.synth``: ``make_sample(seed, cfg) -> Sample(program, points, mode,
seed)`` with world-metre programs and points; rectangles or L-shapes, rotated, with an optional
inset child layer, optionally a gable or hip roof on the main layer (``roof_prob``), points
sampled on walls and roofs with a little noise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arcpro_geo.dsl import Layer, Program, Roof
from arcpro_geo.model.surface import sample_surface


@dataclass(frozen=True)
class SynthConfig:
    min_points: int = 200
    max_points: int = 600
    child_prob: float = 0.5
    noise_m: float = 0.05
    roof_prob: float = 0.0


@dataclass(frozen=True)
class Sample:
    program: Program
    points: np.ndarray
    mode: str
    seed: int


def _rot(pts, a, dx, dy):
    c, s = math.cos(a), math.sin(a)
    return tuple((float(x * c - y * s + dx), float(x * s + y * c + dy)) for x, y in pts)


def make_sample(seed: int, cfg: SynthConfig = SynthConfig()) -> Sample:
    rng = np.random.default_rng(seed)
    w, d = rng.uniform(8, 30), rng.uniform(8, 30)
    if rng.random() < 0.5:
        base = [(0, 0), (w, 0), (w, d), (0, d)]
        mode = "box"
    else:
        cx, cy = w * rng.uniform(0.3, 0.7), d * rng.uniform(0.3, 0.7)
        base = [(0, 0), (w, 0), (w, cy), (cx, cy), (cx, d), (0, d)]
        mode = "L"
    a, dx, dy = rng.uniform(-math.pi, math.pi), rng.uniform(-100, 100), rng.uniform(-100, 100)
    gz = float(rng.uniform(-5, 20))
    roof = None
    if cfg.roof_prob > 0 and rng.random() < cfg.roof_prob:
        roof = Roof("gable", float(rng.uniform(2, 5)), 0) if rng.random() < 0.5 else Roof("hip", float(rng.uniform(2, 5)))
        mode += "+" + roof.type
    layers = [Layer("L1", None, float(rng.uniform(3, 25)), _rot(base, a, dx, dy), roof)]
    if rng.random() < cfg.child_prob:
        m = min(w, d) * rng.uniform(0.1, 0.25)
        cw = min(w, d) * 0.4
        child = [(m, m), (m + cw, m), (m + cw, m + cw), (m, m + cw)]
        layers.append(Layer("L2", "L1", float(rng.uniform(2, 10)), _rot(child, a, dx, dy)))
        mode += "+child"
    program = Program(gz, tuple(layers))
    n = int(rng.integers(cfg.min_points, cfg.max_points + 1))
    pts = sample_surface(program, n, rng)
    pts = pts + rng.normal(0, cfg.noise_m, pts.shape)
    return Sample(program, pts, mode, seed)


def flaky_sample(seed: int, cfg: SynthConfig = SynthConfig()) -> Sample:
    """make_sample, except that every third seed raises (a generator bug on some seeds)."""
    if seed % 3 == 0:
        raise ValueError(f"synthetic failure on seed {seed}")
    return make_sample(seed, cfg)


def save_tiny_checkpoint(path, seed: int = 0):
    """An untrained ``tiny`` model saved at ``path`` (its weights drawn after ``torch.manual_seed(seed)``)."""
    import torch

    from arcpro_geo.model.checkpoint import build_metadata, save_checkpoint
    from arcpro_geo.model.config import model_config
    from arcpro_geo.model.net import ArcProModel

    torch.manual_seed(seed)
    model = ArcProModel(model_config("tiny")).eval()
    save_checkpoint(path, model, build_metadata(model, step=0))
    return path
