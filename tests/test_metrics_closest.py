"""The fast point-to-surface distance of the per-building fit against trimesh's exact one: equal
to float32's resolution on compiled buildings (with roofs, children, in CRS-sized coordinates),
exact on points that lie on the surface, and the same fit figures as ``exact=True``."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from arcpro_geo.compiler import compile_program
from arcpro_geo.metrics import point_fit, point_to_surface
from arcpro_geo.metrics.closest import _triangle_distance, fast_point_to_surface
from arcpro_geo.synth.airborne import make_airborne_sample

pytest.importorskip("open3d")


def test_triangle_distance_is_exact_on_random_triangles():
    rng = np.random.default_rng(3)
    n = 4000
    a, b, c = (rng.normal(size=(n, 3)) for _ in range(3))
    p = rng.normal(size=(n, 3)) * 2
    mine = _triangle_distance(p, a, b, c)
    for i in range(0, n, 97):  # trimesh on each triangle alone
        tri = np.stack([a[i], b[i], c[i]])[None]
        ref = trimesh.triangles.closest_point(tri, p[i][None])
        assert mine[i] == pytest.approx(float(np.linalg.norm(ref[0] - p[i])), abs=1e-9)


@pytest.mark.parametrize("seed", range(12))
def test_fast_equals_exact_on_compiled_buildings(seed):
    s = make_airborne_sample(seed)
    offset = np.array([84_000.0, 447_000.0, -2.0])  # RD New sized coordinates
    model = compile_program(s.program.affine(1.0, *offset))
    v = np.asarray(model.vertices)
    rng = np.random.default_rng(seed)
    lo, hi = v.min(0), v.max(0)
    pts = np.concatenate([np.asarray(s.points, dtype=np.float64) + offset,  # its own scan
                          lo + rng.random((500, 3)) * (hi - lo) * 1.4 - (hi - lo) * 0.2])  # around it
    fast = fast_point_to_surface(pts, model.vertices, model.faces)
    exact = point_to_surface(pts, model)
    assert fast is not None and fast.shape == exact.shape
    np.testing.assert_allclose(fast, exact, atol=2e-5, rtol=0)
    on_surface, _ = trimesh.sample.sample_surface(model.to_trimesh(), 300, seed=seed)
    assert fast_point_to_surface(on_surface, model.vertices, model.faces).max() < 2e-5
    f, e = point_fit(pts, model), point_fit(pts, model, exact=True)
    assert f.rmse_m == pytest.approx(e.rmse_m, abs=2e-5) and f.n_points == e.n_points
    assert f.p90_m == pytest.approx(e.p90_m, abs=2e-5) and f.max_m == pytest.approx(e.max_m, abs=2e-5)


def test_fit_accepts_vertex_face_pairs_and_falls_back_without_faces():
    box = trimesh.creation.box(extents=(2, 2, 2))
    pts = np.array([[0.0, 0.0, 3.0], [0.0, 0.0, 0.0]])
    assert point_fit(pts, (box.vertices, box.faces)).max_m == pytest.approx(2.0)
    assert fast_point_to_surface(pts, box.vertices, np.zeros((0, 3), dtype=np.int64)) is None


@pytest.mark.parametrize("seed", range(8))
def test_prism_fit_equals_the_mesh_fit(seed):
    """The closed-form fit of a footprint extrusion (the LOD1 candidate of every building) against
    the fit to its compiled mesh, for concave outlines and points inside, outside, above, below."""
    from arcpro_geo.dsl import Layer, Program
    from arcpro_geo.metrics.fit import prism_fit

    rng = np.random.default_rng(seed)
    s = make_airborne_sample(seed)
    contour = tuple(map(tuple, np.asarray(s.footprint if s.footprint is not None else s.program.layers[0].contour)))
    h = float(rng.uniform(3, 15))
    model = compile_program(Program(0.0, (Layer("L1", None, h, contour),)))
    c = np.asarray(contour)
    lo, hi = c.min(0), c.max(0)
    xy = lo + rng.random((3000, 2)) * (hi - lo) * 1.6 - (hi - lo) * 0.3
    z = rng.uniform(-0.3 * h, 1.4 * h, 3000)
    pts = np.column_stack([xy, z])
    pts[:50, 2] = h  # exactly on the roof plane
    pts[50:100, :2] = c[rng.integers(0, len(c), 50)]  # exactly above / on the corners
    got, ref = prism_fit(contour, h, pts), point_fit(pts, model, exact=True)
    for k in ("rmse_m", "p90_m", "mean_m", "max_m"):
        assert getattr(got, k) == pytest.approx(getattr(ref, k), abs=1e-9), k
