"""Geometry compiler: known solids, face merging, holes, overlaps, post-conditions, random programs."""
import math

import numpy as np
import pytest
import trimesh
from shapely.geometry import Polygon

from arcpro_geo.compiler import (
    GROUND, ROOF, WALL, BuildingModel, CompileError, compile_program, expected_volume, export_mesh,
    sum_of_layer_volumes,
)
from arcpro_geo.dsl import Layer, Program, check_program, parse_program


def rect(x0, y0, x1, y1):
    return ((float(x0), float(y0)), (float(x1), float(y0)), (float(x1), float(y1)), (float(x0), float(y1)))


def prog(*layers, ground=0.0):
    return Program(float(ground), tuple(Layer(n, p, float(h), c) for n, p, h, c in layers))


def assert_solid(model: BuildingModel):
    mesh = trimesh.Trimesh(model.vertices, model.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert model.volume > 0
    assert len(model.face_kind) == len(model.face_layer) == len(model.face_surface) == model.n_faces
    assert model.face_surface.max() == len(model.surfaces) - 1


def test_box_has_six_surfaces_twelve_triangles_eight_vertices():
    m = compile_program(prog(("L1", None, 10, rect(0, 0, 20, 10))), id="box")
    assert (m.n_vertices, m.n_faces, m.n_planes) == (8, 12, 6)
    assert m.volume == pytest.approx(2000.0, rel=1e-12)
    assert sorted(s.kind for s in m.surfaces) == [GROUND, WALL, WALL, WALL, WALL, ROOF]
    assert m.id == "box" and m.lod == "2.2"
    assert_solid(m)


def test_box_at_crs_scale_is_exact_in_float64():
    x0, y0 = 85123.25, 446789.5
    m = compile_program(prog(("L1", None, 7.5, rect(x0, y0, x0 + 12, y0 + 8)), ground=-3.25))
    got = {tuple(v) for v in m.vertices.tolist()}
    want = {(x, y, z) for x in (x0, x0 + 12) for y in (y0, y0 + 8) for z in (-3.25, 4.25)}
    assert got == want  # snapped to the program's exact numbers, not float32 round-offs
    assert m.volume == pytest.approx(12 * 8 * 7.5, rel=1e-12)


def test_stacked_boxes_sharing_a_wall_plane_merge_into_an_l_shaped_surface():
    m = compile_program(prog(("L1", None, 5, rect(0, 0, 10, 10)), ("L2", "L1", 5, rect(0, 0, 5, 10))))
    assert_solid(m)
    assert m.volume == pytest.approx(750.0)
    assert m.n_planes == 8  # ground, 4 walls of which 2 L-shaped + x=0 merged, L1 roof, L2 wall, L2 roof
    assert m.n_vertices == 12
    front = [s for s in m.surfaces if s.kind == WALL and np.allclose(m.vertices[list(s.exterior), 1], 0.0)]
    assert len(front) == 1 and len(front[0].exterior) == 6  # L-shape: six corners
    west = [s for s in m.surfaces if s.kind == WALL and np.allclose(m.vertices[list(s.exterior), 0], 0.0)]
    assert len(west) == 1 and len(west[0].exterior) == 4  # full-height rectangle, mid vertices dropped


def test_child_in_the_middle_gives_the_parent_roof_a_hole():
    m = compile_program(prog(("L1", None, 5, rect(0, 0, 10, 10)), ("L2", "L1", 5, rect(3, 3, 6, 6))), id="t")
    assert_solid(m)
    roofs = [s for s in m.surfaces if s.kind == ROOF]
    assert sorted(len(s.holes) for s in roofs) == [0, 1]
    ring_roof = next(s for s in roofs if s.holes)
    assert ring_roof.layer == 0
    hole = m.vertices[list(ring_roof.holes[0])]
    assert np.allclose(hole[:, 2], 5.0) and sorted(map(tuple, hole[:, :2].tolist())) == [(3, 3), (3, 6), (6, 3), (6, 6)]
    # outer ring counter-clockwise from above (outward normal up), hole the other way
    ext = m.vertices[list(ring_roof.exterior)][:, :2]
    assert Polygon(ext).exterior.is_ccw and not Polygon(hole[:, :2]).exterior.is_ccw
    roof_area = sum(
        0.5 * np.linalg.norm(np.cross(*(m.vertices[f[1:]] - m.vertices[f[0]])))
        for f, s in zip(m.faces, m.face_surface) if m.surfaces[s] is ring_roof
    )
    assert roof_area == pytest.approx(100 - 9)
    assert m.n_planes == 11 and m.n_vertices == 16


def test_face_labels_and_layers():
    m = compile_program(prog(("L1", None, 4, rect(0, 0, 10, 10)), ("L2", "L1", 6, rect(2, 2, 8, 8))))
    normals = np.cross(m.vertices[m.faces[:, 1]] - m.vertices[m.faces[:, 0]], m.vertices[m.faces[:, 2]] - m.vertices[m.faces[:, 0]])
    assert np.all(normals[m.face_kind == ROOF][:, 2] > 0)
    assert np.all(normals[m.face_kind == GROUND][:, 2] < 0)
    assert np.allclose(normals[m.face_kind == WALL][:, 2], 0)
    top = m.face_kind == ROOF
    z = m.vertices[m.faces[top]][:, :, 2].mean(axis=1)
    assert set(zip(m.face_layer[top].tolist(), np.round(z, 9).tolist())) == {(0, 4.0), (1, 10.0)}
    for s in m.surfaces:
        assert s.kind == m.face_kind[m.face_surface == m.surfaces.index(s)][0]


def test_overlapping_roots_volume_is_the_union():
    p = prog(("A", None, 6, rect(0, 0, 10, 10)), ("B", None, 9, rect(5, 5, 15, 15)))
    m = compile_program(p)
    assert_solid(m)
    want = 100 * 6 + 100 * 9 - 25 * 6
    assert m.volume == pytest.approx(want) and expected_volume(p) == pytest.approx(want)
    assert max(l.area * l.h for l in p.layers) < m.volume < sum_of_layer_volumes(p)
    ground = m.face_kind == GROUND
    tri = m.vertices[m.faces[ground]]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    assert area == pytest.approx(175.0)
    assert sum(s.kind == GROUND for s in m.surfaces) == 1


def test_multi_child_program_and_touching_siblings():
    p = prog(
        ("L1", None, 3, rect(0, 0, 30, 12)),
        ("L2", "L1", 9, rect(0, 0, 10, 12)),
        ("L3", "L1", 4, rect(10, 0, 20, 12)),  # touches L2 along x = 10
        ("L4", "L1", 6, rect(22, 2, 28, 10)),
        ("L5", "L2", 2, rect(2, 2, 8, 10)),
    )
    m = compile_program(p)
    assert_solid(m)
    assert m.volume == pytest.approx(sum_of_layer_volumes(p))
    assert set(np.unique(m.face_layer).tolist()) == {0, 1, 2, 3, 4}
    # the walls of L1, L2 and L3 at y = 0 are one surface
    front = [s for s in m.surfaces if s.kind == WALL and np.allclose(m.vertices[list(s.exterior), 1], 0.0)]
    assert len(front) == 1


def test_rotated_program_matches_the_axis_aligned_one():
    base = prog(("L1", None, 5, rect(0, 0, 10, 6)), ("L2", "L1", 4, rect(2, 1, 6, 5)))
    a = math.radians(33.0)
    turned = base.map_xy(lambda x, y: (x * math.cos(a) - y * math.sin(a) + 1000.0, x * math.sin(a) + y * math.cos(a)))
    m0, m1 = compile_program(base), compile_program(turned)
    assert (m0.n_planes, m0.n_faces, m0.n_vertices) == (m1.n_planes, m1.n_faces, m1.n_vertices)
    assert m1.volume == pytest.approx(m0.volume, rel=1e-9)


def test_text_program_compiles():
    p = parse_program(
        "Φ = SetGround(z=2.0)\n"
        "L1 = CreateLayer(parent=Φ, h=10.0, c=[(0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0)])\n"
        "L2 = CreateLayer(parent=L1, h=4.0, c=[(2.0, 2.0), (18.0, 2.0), (10.0, 8.0)])\n"
    )
    m = compile_program(p)
    assert_solid(m)
    assert m.vertices[:, 2].min() == 2.0 and m.vertices[:, 2].max() == 16.0


def test_invalid_program_raises_compile_error_with_reason():
    bad = prog(("L1", None, 5, rect(0, 0, 10, 10)), ("L2", "L1", 5, rect(5, 5, 15, 15)))  # sticks out
    with pytest.raises(CompileError) as e:
        compile_program(bad)
    assert e.value.reason == "invalid_program" and "not inside" in str(e.value)
    assert isinstance(e.value, ValueError)
    with pytest.raises(CompileError) as e:
        compile_program(prog(("L1", None, float("nan"), rect(0, 0, 1, 1))))
    assert e.value.reason == "invalid_program"
    with pytest.raises(CompileError):
        compile_program(Program(0.0, ()))


def test_unknown_reason_is_rejected():
    with pytest.raises(ValueError):
        CompileError("whatever", "x")


def test_post_condition_catches_a_wrong_mesh():
    from arcpro_geo.compiler.postcheck import check_solid

    p = prog(("L1", None, 10, rect(0, 0, 20, 10)))
    m = compile_program(p)
    with pytest.raises(CompileError) as e:
        check_solid(p, m.vertices, m.faces[:-1], m.face_kind[:-1], 20.0)
    assert e.value.reason == "not_watertight"
    taller = prog(("L1", None, 11, rect(0, 0, 20, 10)))
    with pytest.raises(CompileError) as e:
        check_solid(taller, m.vertices, m.faces, m.face_kind, 20.0)
    assert e.value.reason == "volume_mismatch"
    kinds = m.face_kind.copy()
    kinds[kinds == GROUND] = WALL
    with pytest.raises(CompileError) as e:
        check_solid(p, m.vertices, m.faces, kinds, 20.0)
    assert e.value.reason == "footprint_mismatch"


# --- random programs ------------------------------------------------------------------------------

def _rot_rect(rng, cx, cy, w, d, ang):
    c, s = math.cos(ang), math.sin(ang)
    return tuple((float(cx + c * x - s * y), float(cy + s * x + c * y)) for x, y in
                 ((-w / 2, -d / 2), (w / 2, -d / 2), (w / 2, d / 2), (-w / 2, d / 2)))


def _sub_rect(rng, parent):
    """A rectangle in the parent rectangle's own frame; with luck it shares the parent's walls."""
    p0, p1, p3 = (np.array(parent[k]) for k in (0, 1, 3))
    u, v = p1 - p0, p3 - p0
    a = np.sort(rng.choice([0.0, 1.0, *rng.uniform(0.05, 0.95, 2)], 2, replace=False))
    b = np.sort(rng.choice([0.0, 1.0, *rng.uniform(0.05, 0.95, 2)], 2, replace=False))
    if a[1] - a[0] < 0.1 or b[1] - b[0] < 0.1:
        return None
    return tuple(tuple(map(float, p0 + s * u + t * v)) for s, t in ((a[0], b[0]), (a[1], b[0]), (a[1], b[1]), (a[0], b[1])))


def random_program(rng) -> Program:
    off = np.array([85000.0, 445000.0]) if rng.random() < 0.3 else rng.uniform(-50, 50, 2)
    layers = []
    for _ in range(int(rng.integers(1, 3))):
        ang = rng.uniform(0, np.pi) if rng.random() < 0.6 else 0.0
        c = _rot_rect(rng, *(off + rng.uniform(-6, 6, 2)), rng.uniform(5, 30), rng.uniform(5, 30), ang)
        layers.append(Layer(f"L{len(layers) + 1}", None, float(rng.uniform(2, 15)), c))
    for _ in range(int(rng.integers(0, 6))):
        parent = layers[int(rng.integers(0, len(layers)))]
        if rng.random() < 0.6:
            c = _sub_rect(rng, parent.contour)
        else:
            pp = Polygon(parent.contour)
            r = math.sqrt(pp.area) * rng.uniform(0.1, 0.3)
            c = _rot_rect(rng, pp.centroid.x, pp.centroid.y, 2 * r, 1.5 * r, rng.uniform(0, np.pi))
            c = c if pp.covers(Polygon(c)) else None
        if c is not None:
            layers.append(Layer(f"L{len(layers) + 1}", parent.name, float(rng.uniform(1, 10)), c))
    return Program(float(rng.uniform(-5, 50)), tuple(layers))


def test_random_programs_are_watertight_with_the_exact_volume():
    rng = np.random.default_rng(20250611)
    n_multi = n_overlap = 0
    for _ in range(200):
        p = random_program(rng)
        check_program(p)
        m = compile_program(p)
        assert_solid(m)
        want = expected_volume(m.program)  # the welded program: vertices moved by <= the tolerance
        assert m.volume == pytest.approx(want, rel=1e-7)
        assert m.volume == pytest.approx(expected_volume(p), rel=5e-3)  # welding moves <= 1e-3 x extent
        n_multi += len(p.layers) > 2
        n_overlap += want < sum_of_layer_volumes(p) * (1 - 1e-9)
    assert n_multi > 50 and n_overlap > 10  # the sample really covers multi-layer and overlapping trees


def test_export_mesh_round_trips_with_the_building_id(tmp_path):
    x0, y0 = 85000.0, 445000.0
    m = compile_program(prog(("L1", None, 5, rect(x0, y0, x0 + 10, y0 + 10)), ("L2", "L1", 5, rect(x0 + 3, y0 + 3, x0 + 6, y0 + 6))), id="bldg-42")
    for ext in ("obj", "ply", "glb"):
        path = export_mesh(m, tmp_path / f"b.{ext}")
        loaded = trimesh.load(path, process=False)
        if isinstance(loaded, trimesh.Scene):
            assert list(loaded.geometry) == ["bldg-42"]
            loaded = loaded.to_geometry()
        assert len(loaded.faces) == m.n_faces
        assert np.abs(np.sort(loaded.vertices, axis=0) - np.sort(m.vertices, axis=0)).max() < 1e-6
        assert loaded.volume == pytest.approx(m.volume, rel=1e-6)
    assert "o bldg-42" in (tmp_path / "b.obj").read_text()
    assert b"property double x" in (tmp_path / "b.ply").read_bytes()[:400]
    with pytest.raises(ValueError):
        export_mesh(m, tmp_path / "b.stl")


def test_one_thousand_synthesised_programs_compile_watertight_with_the_exact_volume():
    synth = pytest.importorskip("arcpro_geo.synth.trees")
    rng = np.random.default_rng(7)
    for _ in range(1000):
        p, mode = synth.synth_program(rng)
        m = compile_program(p)
        mesh = trimesh.Trimesh(m.vertices, m.faces, process=False)
        assert mesh.is_watertight and mesh.is_winding_consistent, mode
        assert m.volume == pytest.approx(expected_volume(m.program), rel=1e-7), mode
        # welding moves corners by up to 1e-3 x the extent; a roof's planes follow its contour's span, so a
        # roofed layer's volume moves a little more than a prism's
        assert m.volume == pytest.approx(expected_volume(p), rel=1e-2), mode
