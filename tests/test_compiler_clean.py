"""What val3dity found in compiled buildings, as cases: a child standing with one corner on its
parent's edge (the parent's roof touches its hole at a point), and contours with features far below
the model's resolution (near-duplicate vertices, a vertex a hair off a straight edge, a zero-width
spike). Every ring must be simple and no two vertices may be closer than the feature length."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree
from shapely.geometry import LinearRing, Polygon

from arcpro_geo.compiler import ROOF, compile_program, expected_volume, program_tolerance
from arcpro_geo.compiler.clean import feature_length, simplify_contour
from arcpro_geo.dsl import Layer, Program, Roof, check_program

X0, Y0 = 85_000.0, 447_000.0


def _rings_are_simple(model) -> None:
    for s in model.surfaces:
        for ring in (s.exterior, *s.holes):
            assert len(set(ring)) == len(ring), f"ring {ring} passes a vertex twice"


def _no_close_vertices(model) -> None:
    length = feature_length(program_tolerance(model.program))
    d, _ = cKDTree(model.vertices).query(model.vertices, k=2)
    assert d[:, 1].min() >= length, f"two vertices {d[:, 1].min():.2e} apart (feature length {length:.2e})"


def test_child_touching_its_parents_edge_at_one_corner_gives_a_hole_touching_the_exterior():
    parent = ((X0, Y0), (X0 + 20, Y0), (X0 + 20, Y0 + 12), (X0, Y0 + 12))
    child = ((X0 + 8, Y0 + 3), (X0 + 14, Y0 + 6), (X0 + 20, Y0 + 9), (X0 + 11, Y0 + 10))  # (20, 9) on the wall
    p = Program(0.5, (Layer("L1", None, 6.0, parent), Layer("L2", "L1", 4.0, child)))
    check_program(p)
    m = compile_program(p)
    _rings_are_simple(m)
    roof = [s for s in m.surfaces if s.kind == ROOF and s.layer == 0]
    assert len(roof) == 1 and len(roof[0].holes) == 1
    ext, hole = roof[0].exterior, roof[0].holes[0]
    assert len(set(ext) & set(hole)) == 1  # the one corner they share
    assert m.volume == pytest.approx(expected_volume(p), rel=1e-9)


def test_sub_resolution_features_are_dropped_before_the_union():
    tiny = 2e-4  # 0.2 mm in a 20 m building
    c = [(X0, Y0), (X0 + 10, Y0), (X0 + 10 + tiny, Y0 + tiny), (X0 + 20, Y0), (X0 + 20, Y0 + 12),
         (X0 + 12, Y0 + 12 + 3e-5), (X0, Y0 + 12)]  # a near-duplicate and a vertex off a straight edge
    spike = [(X0 + 2, Y0 + 2), (X0 + 9, Y0 + 2), (X0 + 9, Y0 + 8), (X0 + 5, Y0 + 8),
             (X0 + 5 + 1e-7, Y0 + 11.5), (X0 + 5 - 1e-7, Y0 + 8), (X0 + 2, Y0 + 8)]  # zero-width spike
    p = Program(0.0, (Layer("L1", None, 5.0, tuple(c)), Layer("L2", "L1", 3.0, tuple(spike))))
    m = compile_program(p)
    _rings_are_simple(m)
    _no_close_vertices(m)
    assert [len(l.contour) for l in m.program.layers] == [4, 4]
    assert m.volume == pytest.approx(expected_volume(p), rel=1e-4)


def test_simplify_contour_keeps_real_corners_and_exact_coordinates():
    c = ((0.0, 0.0), (4.0, 0.0), (4.0, 0.02), (5.0, 0.02), (5.0, 3.0), (2.5, 3.0 + 1e-4), (0.0, 3.0))
    out = simplify_contour(c, 1e-3)
    assert out == ((0.0, 0.0), (4.0, 0.0), (4.0, 0.02), (5.0, 0.02), (5.0, 3.0), (0.0, 3.0))  # 2 cm step kept
    assert LinearRing(out).is_simple
    assert simplify_contour(out[:3], 10.0) == out[:3]  # never below a triangle
    assert all(math.isfinite(v) for p in out for v in p) and set(out) <= set(c)


@pytest.mark.parametrize("seed", range(3))
def test_random_near_miss_programs_have_simple_rings_and_separated_vertices(seed):
    rng = np.random.default_rng(seed)
    for _ in range(20):
        w, d = rng.uniform(6, 30, 2)
        base = [(X0, Y0), (X0 + w, Y0), (X0 + w, Y0 + d), (X0, Y0 + d)]
        k = int(rng.integers(0, 4))  # a near-duplicate of one corner, < 1 mm away
        a, b = base[k], base[(k + 1) % 4]
        t = rng.uniform(1e-5, 5e-4) / math.dist(a, b)
        base.insert(k + 1, (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]) + rng.uniform(-2e-5, 2e-5)))
        cx, cy = X0 + w * rng.uniform(0.3, 0.7), Y0 + d * rng.uniform(0.3, 0.7)
        child = ((cx, Y0 + rng.uniform(0, 3e-4)), (X0 + w - rng.uniform(0, 3e-4), cy),
                 (cx, Y0 + d - 1.0), (X0 + 1.0, cy))  # corners within 0.3 mm of the parent's walls
        p = Program(0.0, (Layer("L1", None, 4.0, tuple(base)), Layer("L2", "L1", 3.0, child)))
        m = compile_program(p)
        _rings_are_simple(m)
        _no_close_vertices(m)


def test_roots_touching_along_an_edge_are_separate_parts():
    """Two roots that share only a vertical edge: no mesh vertex is shared (each part a closed
    2-manifold), so the writers give each its own solid."""
    from arcpro_geo.export.cityjson import _components

    a = ((X0, Y0), (X0 + 10, Y0), (X0 + 10, Y0 + 8), (X0, Y0 + 8))
    b = ((X0 + 10, Y0 + 8), (X0 + 18, Y0 + 8), (X0 + 18, Y0 + 15), (X0 + 10, Y0 + 15))
    p = Program(0.0, (Layer("L1", None, 4.0, a), Layer("L2", None, 6.0, b), Layer("L3", "L2", 2.0,
                      ((X0 + 12, Y0 + 10), (X0 + 16, Y0 + 10), (X0 + 16, Y0 + 13), (X0 + 12, Y0 + 13)))))
    m = compile_program(p)
    comps = _components(m)
    assert len(comps) == 2
    used = [{k for si in c for r in (m.surfaces[si].exterior, *m.surfaces[si].holes) for k in r} for c in comps]
    assert not used[0] & used[1]
    assert sorted({m.surfaces[si].layer for si in comps[1]}) == [1, 2]  # the second root with its child
    assert m.volume == pytest.approx(expected_volume(p), rel=1e-9)


def test_nearly_coincident_walls_of_overlapping_roots_coincide():
    """Overlapping roots whose walls are 10 micrometres apart: no zero-width wall face remains."""
    a = ((X0, Y0), (X0 + 12, Y0), (X0 + 12, Y0 + 9), (X0, Y0 + 9))
    b = ((X0 + 6, Y0 + 9 - 1e-5), (X0 + 6, Y0 + 3), (X0 + 20, Y0 + 3), (X0 + 20, Y0 + 9 + 1e-5))
    p = Program(0.0, (Layer("L1", None, 5.0, a), Layer("L2", None, 5.5, b)))
    m = compile_program(p)
    _rings_are_simple(m)
    _no_close_vertices(m)


def test_siblings_touching_at_one_corner_are_parted():
    """Two children of one layer that meet at a single corner (their walls diverge from it) would
    meet along a vertical edge: the later one's corner steps back by the feature length. With a
    third sibling filling around the point, nothing moves."""
    parent = ((X0, Y0), (X0 + 20, Y0), (X0 + 20, Y0 + 20), (X0, Y0 + 20))
    a = ((X0 + 2, Y0 + 2), (X0 + 10, Y0 + 2), (X0 + 10, Y0 + 10), (X0 + 2, Y0 + 9))
    b = ((X0 + 10, Y0 + 10), (X0 + 18, Y0 + 11), (X0 + 18, Y0 + 18), (X0 + 11, Y0 + 18))
    p = Program(0.0, (Layer("L1", None, 3.0, parent), Layer("L2", "L1", 4.0, a), Layer("L3", "L1", 4.0, b)))
    m = compile_program(p)
    moved = m.program.layers[2].contour
    assert moved[0] != b[0] and moved[1:] == b[1:]
    assert math.dist(moved[0], b[0]) == pytest.approx(feature_length(program_tolerance(p)), rel=1e-6)
    assert Polygon(moved).distance(Polygon(a)) > 0
    filler = ((X0 + 10, Y0 + 2), (X0 + 18, Y0 + 2), (X0 + 18, Y0 + 11), (X0 + 10, Y0 + 10))
    q = Program(0.0, p.layers + (Layer("L4", "L1", 4.0, filler),))
    assert compile_program(q).program.layers[2].contour == b


def test_abutting_roots_split_at_different_points_share_their_wall_exactly():
    """A footprint split into parts: one root's wall is split by the corners of two others, whose
    corner lies on it only up to float rounding. The corner joins the first root's contour, the
    shared stretches coincide and no zero-width slot is left in the ground surface."""
    t = 0.37  # a corner on the slanted shared wall, computed, so only up to rounding on it
    a0, a1 = (X0 + 10.0, Y0 + 0.3), (X0 + 10.6, Y0 + 12.1)
    mid = (a0[0] + t * (a1[0] - a0[0]), a0[1] + t * (a1[1] - a0[1]))
    east = (a0, (X0 + 18, Y0), (X0 + 18, Y0 + 12), a1)
    south = ((X0, Y0), a0, mid, (X0, Y0 + 5))
    north = ((X0, Y0 + 5), mid, a1, (X0, Y0 + 12))
    p = Program(0.0, (Layer("L1", None, 6.0, east), Layer("L2", None, 9.0, south), Layer("L3", None, 4.0, north)))
    m = compile_program(p)
    _rings_are_simple(m)
    assert m.program.layers[1].contour[2] in m.program.layers[0].contour  # the (welded) corner
    ground = [s for s in m.surfaces if s.kind == 0]
    assert len(ground) == 1 and not ground[0].holes  # one ground face, no slot


#: A Delft building as the GIS model predicted it: welding drops three of L3's thirteen vertices,
#: among them some before its gable's edge 11, which then pointed past the contour (IndexError).
DELFT_GABLE = {"ground_z": 0.215, "layers": [
    {"name": "L1", "parent": None, "h": 2.802550096511841, "contour": [
        [84930.795, 447605.022], [84932.876, 447602.959], [84932.012, 447602.088], [84933.631, 447600.482],
        [84941.125, 447607.881], [84940.91879123471, 447608.04638150224], [84940.852, 447607.978],
        [84940.13, 447608.679], [84937.346, 447611.548], [84937.252, 447611.452]]},
    {"name": "L2", "parent": None, "h": 8.407650289535525, "contour": [
        [84932.012, 447602.088], [84933.631, 447600.482], [84935.21814363064, 447602.04902371543],
        [84933.48885508666, 447603.7790368253], [84932.876, 447602.959]],
     "roof": {"type": "shed", "rise": 3.1071751070022584, "edge": 0}},
    {"name": "L3", "parent": "L1", "h": 5.05677517414093, "contour": [
        [84931.85210198844, 447605.4164003118], [84933.31653316115, 447603.779068951],
        [84932.8856159074, 447603.17602252593], [84932.77182493995, 447603.0622739783], [84932.876, 447602.959],
        [84932.04489537577, 447602.1211618892], [84933.65739526451, 447600.50806065684],
        [84934.17289497345, 447601.01702547487], [84940.98561380053, 447607.8272046069],
        [84940.27045000062, 447608.5426351102], [84940.13, 447608.679], [84939.99280938265, 447608.8203792677],
        [84937.71210760406, 447611.10193158]],
     "roof": {"type": "gable", "rise": 3.8382751321792603, "edge": 11}}]}


def test_simplified_contour_keeps_its_roof_edge_on_the_same_wall():
    import json

    from arcpro_geo.compiler import compile_program
    from arcpro_geo.compiler.clean import clean_program, feature_length
    from arcpro_geo.compiler.compile import program_tolerance
    from arcpro_geo.dsl import loads_json

    program = loads_json(json.dumps(DELFT_GABLE))
    tol = program_tolerance(program)
    cleaned = clean_program(program, feature_length(tol), tol)
    before, after = program.layers[2], cleaned.layers[2]
    assert len(after.contour) < len(before.contour)  # the case: vertices were dropped
    assert after.roof.edge < len(after.contour)
    old = [tuple(p) for p in before.contour]
    start = next(old[(before.roof.edge - k) % len(old)] for k in range(len(old))
                 if old[(before.roof.edge - k) % len(old)] in after.contour)
    assert after.contour[after.roof.edge] == start  # its wall's start, or the kept vertex before it
    model = compile_program(program)  # was IndexError inside the weld
    assert model.n_faces > 0
    gable = next(l for l in model.program.layers if l.name == "L3")
    assert gable.roof.type == "gable" and gable.roof.edge < len(gable.contour)


def test_roof_edge_moves_to_the_previous_kept_vertex_when_its_own_is_dropped():
    from arcpro_geo.compiler.clean import _kept_roof

    square = ((0.0, 0.0), (5.0, 0.0), (10.0, 1e-6), (10.0, 10.0), (0.0, 10.0))  # vertex 2 a hair off the line
    layer = Layer("L1", None, 3.0, square, Roof("gable", 2.0, 2))
    simplified = ((0.0, 0.0), (5.0, 0.0), (10.0, 10.0), (0.0, 10.0))
    assert _kept_roof(layer, simplified).edge == 1  # the edge from (5, 0): the same wall line
    assert _kept_roof(Layer("L1", None, 3.0, square, Roof("hip", 2.0, 0)), simplified).edge == 0
