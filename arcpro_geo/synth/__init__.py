"""Procedural synthesis of architectural programs and their point clouds (paper §4.2, §5.1).

``make_sample(seed, cfg)`` is the training data source: a valid program in world metres (canonical
breadth-first order) from one of six tree modes, and an augmented point cloud sampled from its
exterior surface. See docs/synthesis.md.
"""
from .config import (DEFAULT_CONFIG, DEFAULT_MODE_WEIGHTS, MODE_NAMES, PRESETS, SYNTH_VERSION, SynthConfig,
                     config_to_json, preset)
from .contours import valid_contour
from .footprints import load_footprint_bank, procedural_footprint
from .sample import Sample, make_sample
from .sampling import sample_points
from .trees import synth_program

__all__ = [
    "DEFAULT_CONFIG", "DEFAULT_MODE_WEIGHTS", "MODE_NAMES", "PRESETS", "SYNTH_VERSION", "Sample", "SynthConfig",
    "config_to_json", "load_footprint_bank", "make_sample", "preset", "procedural_footprint", "sample_points",
    "synth_program", "valid_contour",
]
