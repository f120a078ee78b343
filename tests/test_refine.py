"""Geometry refinement: snapping near-miss programs onto their parents' vertices and edges."""
import math

import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon

from arcpro_geo.compiler import compile_program
from arcpro_geo.dsl import Layer, Program, check_program
from arcpro_geo.refine import snap_point, snap_program


def rect(x0, y0, x1, y1):
    return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))


def near_miss() -> Program:
    """A podium with two towers whose walls miss the podium's walls and corners by 0.05 m."""
    return Program(0.0, (
        Layer("L1", None, 5.0, rect(0.0, 0.0, 20.0, 10.0)),
        Layer("L2", "L1", 8.0, ((0.05, 0.05), (9.95, 0.04), (9.96, 9.95), (0.04, 9.96))),
        Layer("L3", "L1", 3.0, ((10.04, 0.05), (19.95, 0.05), (19.96, 9.95), (10.03, 9.95))),
        Layer("L4", "L2", 2.0, ((0.1, 0.1), (5.0, 0.1), (5.0, 5.0), (0.1, 5.0))),
    ))


def on_ring(p, ring) -> bool:
    """True when ``p`` is exactly a vertex of ``ring`` or lies on one of its edges (distance 0)."""
    if tuple(p) in ring:
        return True
    return any(LineString([ring[i], ring[(i + 1) % len(ring)]]).distance(Point(p)) == 0.0 for i in range(len(ring)))


def test_near_miss_program_becomes_exact_and_compiles_to_fewer_faces():
    before = near_miss()
    after = snap_program(before, threshold=0.2)
    check_program(after)
    by = {l.name: l for l in after.layers}
    for name in ("L2", "L3"):
        for p in by[name].contour:
            assert on_ring(p, by["L1"].contour), (name, p)
    for p in by["L4"].contour[:1]:
        assert p in by["L2"].contour  # (0.1, 0.1) snaps to L2's corner, which is now (0, 0)
    assert by["L2"].contour[0] == (0.0, 0.0) and by["L3"].contour[1] == (20.0, 0.0)
    m0, m1 = compile_program(before), compile_program(after)
    assert m1.n_faces < m0.n_faces and m1.n_planes < m0.n_planes
    assert m1.volume == pytest.approx(sum(abs(l.area) * l.h for l in after.layers))


def test_far_vertices_stay_and_heights_names_order_are_kept():
    p = Program(1.0, (
        Layer("A", None, 5.0, rect(0.0, 0.0, 20.0, 10.0)),
        Layer("B", "A", 3.0, ((5.0, 3.0), (15.0, 3.0), (15.0, 7.0), (5.0, 7.0))),
    ))
    q = snap_program(p, 0.5)
    assert q == p
    assert snap_program(p, 0.0) is p


def test_oblique_edges_snap_to_within_rounding():
    a = math.radians(27.0)
    turn = lambda x, y: (x * math.cos(a) - y * math.sin(a), x * math.sin(a) + y * math.cos(a))  # noqa: E731
    p = near_miss().map_xy(turn)
    q = snap_program(p, 0.2)
    check_program(q)
    parent = Polygon(q.layers[0].contour).exterior
    for x, y in q.layers[1].contour + q.layers[2].contour:
        assert parent.distance(Point(x, y)) < 1e-12
    assert compile_program(q).n_planes < compile_program(p).n_planes


def test_siblings_share_vertices_after_snapping():
    p = Program(0.0, (
        Layer("L1", None, 4.0, rect(0.0, 0.0, 20.0, 10.0)),
        Layer("L2", "L1", 6.0, ((2.0, 2.0), (10.0, 2.0), (10.0, 8.0), (2.0, 8.0))),
        Layer("L3", "L1", 3.0, ((10.03, 2.02), (18.0, 2.0), (18.0, 8.0), (10.02, 7.97))),
    ))
    q = snap_program(p, 0.1)
    l2, l3 = q.layers[1].contour, q.layers[2].contour
    assert l3[0] == l2[1] and l3[3] == l2[2]


def test_snapping_that_would_break_a_layer_keeps_its_contour():
    # a sliver child whose two far vertices would both snap onto the same parent corner
    child = ((0.02, 0.01), (3.0, 0.02), (0.03, 0.04))
    p = Program(0.0, (Layer("L1", None, 5.0, rect(0.0, 0.0, 10.0, 10.0)), Layer("L2", "L1", 2.0, child)))
    q = snap_program(p, 0.1)
    check_program(q)
    assert q.layers[1].contour == child


def test_snap_point_prefers_vertices_over_edges():
    ring = rect(0.0, 0.0, 10.0, 10.0)
    assert snap_point((0.05, 0.08), ring, 0.1) == (0.0, 0.0)
    assert snap_point((5.0, 0.08), ring, 0.1) == (5.0, 0.0)
    assert snap_point((5.0, 0.5), ring, 0.1) == (5.0, 0.5)


def test_random_near_misses_stay_valid():
    rng = np.random.default_rng(3)
    for _ in range(100):
        w, d = rng.uniform(8, 30, 2)
        base = rect(0.0, 0.0, float(w), float(d))
        x0, x1 = np.sort(rng.uniform(0, w, 2))
        y0, y1 = np.sort(rng.uniform(0, d, 2))
        if x1 - x0 < 1 or y1 - y0 < 1:
            continue
        jitter = rng.uniform(-0.05, 0.05, (4, 2))
        c = [(float(min(max(x + j[0], 0.0), w)), float(min(max(y + j[1], 0.0), d)))
             for (x, y), j in zip(rect(float(x0), float(y0), float(x1), float(y1)), jitter)]
        p = Program(0.0, (Layer("L1", None, 4.0, base), Layer("L2", "L1", 3.0, tuple(c))))
        try:
            check_program(p)
        except ValueError:
            continue
        q = snap_program(p, 0.1)
        check_program(q)
        compile_program(q)


def test_identical_stacked_layers_merge_without_changing_geometry():
    from arcpro_geo.compiler import compile_program
    from arcpro_geo.refine import merge_redundant_layers

    sq = ((0.0, 0.0), (10.0, 0.0), (10.0, 8.0), (0.0, 8.0))
    inner = ((2.0, 2.0), (6.0, 2.0), (6.0, 6.0), (2.0, 6.0))
    p = Program(1.0, (
        Layer("L1", None, 3.0, sq),
        Layer("L2", "L1", 2.0, sq[1:] + sq[:1]),   # same outline, other start vertex
        Layer("L3", "L2", 4.0, inner),
        Layer("L4", "L3", 1.0, inner),
    ))
    m = merge_redundant_layers(p)
    assert [(l.name, l.parent, l.h) for l in m.layers] == [("L1", None, 5.0), ("L2", "L1", 5.0)]
    a, b = compile_program(p), compile_program(m)
    assert a.volume == pytest.approx(b.volume) and a.n_faces == b.n_faces
    # a child that only covers part of its parent, or one of two children, is kept
    two = Program(0.0, (Layer("L1", None, 3.0, sq), Layer("L2", "L1", 1.0, inner), Layer("L3", "L1", 1.0, sq)))
    assert merge_redundant_layers(two) is two
