"""Training samples: a program and the augmented point cloud sampled from it, fixed by a seed."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dsl.program import Program
from .config import DEFAULT_CONFIG, SynthConfig
from .sampling import sample_points
from .trees import synth_program

@dataclass(frozen=True)
class Sample:
    program: Program  # world metres, valid (check_program passes), canonical BFS order
    points: np.ndarray  # (N, 3) float32, same frame as the program
    mode: str  # the tree mode that produced it (see arcpro_geo.synth.trees)
    seed: int
    footprint: tuple | None = None  # the registered outline (world metres), where the generator makes one


def make_sample(seed: int, cfg: SynthConfig = DEFAULT_CONFIG) -> Sample:
    """The sample of ``seed``: ``np.random.default_rng(seed)`` is its only source of randomness,
    so the same seed and configuration give the same program and points on every machine and
    in every DataLoader worker."""
    rng = np.random.default_rng(seed)
    program, mode = synth_program(rng, cfg)
    points = sample_points(program, rng, cfg)
    return Sample(program, points, mode, int(seed))
