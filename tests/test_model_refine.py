"""Continuous refinement moves a near-miss program onto its points and keeps it valid."""
import numpy as np

from arcpro_geo.dsl import Layer, Program, check_program
from arcpro_geo.model.refine_fit import refine_program
from arcpro_geo.model.surface import fit_error, hausdorff, sample_surface


def test_refinement_recovers_a_perturbed_program():
    truth = Program(-0.4, (
        Layer("L1", None, 0.5, ((-0.4, -0.3), (0.4, -0.3), (0.4, 0.3), (-0.4, 0.3))),
        Layer("L2", "L1", 0.3, ((-0.2, -0.1), (0.1, -0.1), (0.1, 0.2), (-0.2, 0.2))),
    ))
    pts = sample_surface(truth, 1500, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    near = Program(truth.ground_z + 0.01, tuple(
        Layer(l.name, l.parent, l.h - 0.012, tuple((x + rng.uniform(-0.01, 0.01), y + rng.uniform(-0.01, 0.01)) for x, y in l.contour))
        for l in truth.layers))
    out = refine_program(near, pts, steps=80)
    assert out is not None
    check_program(out)
    assert [len(l.contour) for l in out.layers] == [4, 4]
    assert fit_error(out, pts) < fit_error(near, pts)
    assert hausdorff(out, truth) < 0.8 * hausdorff(near, truth)
    assert hausdorff(truth, truth) < 1e-9
