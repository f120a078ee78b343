"""Pitched roofs: exact solids (analytic volumes, tops, faces, labels, slopes), refusals, children on
pitched parents, snapping/merging/canonical order keeping roofs, random roofed programs."""
import math

import numpy as np
import pytest
import trimesh
from shapely.geometry import Point, Polygon

from arcpro_geo.compiler import GROUND, ROOF, WALL, CompileError, compile_program
from arcpro_geo.compiler.build import _closed
from arcpro_geo.compiler.roofs import is_convex, layer_solid, roof_shape, roof_volume
from arcpro_geo.compiler.types import mesh_volume
from arcpro_geo.compiler.volume import roofed_volume
from arcpro_geo.dsl import Layer, Program, ProgramError, Roof, canonicalize, check_program
from arcpro_geo.refine.simplify import merge_redundant_layers
from arcpro_geo.refine.snap import snap_program

L, W, H, R = 12.0, 8.0, 6.0, 3.0
RECT = ((0.0, 0.0), (L, 0.0), (L, W), (0.0, W))
L_SHAPE = ((0.0, 0.0), (10.0, 0.0), (10.0, 4.0), (4.0, 4.0), (4.0, 10.0), (0.0, 10.0))


def one(roof, contour=RECT, h=H, ground=1.5):
    return Program(ground, (Layer("L1", None, h, contour, roof),))


def analytic_roof(kind):
    return {"gable": L * W * R / 2, "shed": L * W * R / 2, "pyramid": L * W * R / 3,
            "hip": R * W * (3 * L - W) / 6}[kind]


@pytest.mark.parametrize("kind", ["gable", "shed", "hip", "pyramid"])
@pytest.mark.parametrize("edge", [0, 1])
def test_rectangle_volumes_and_tops_are_analytic(kind, edge):
    m = compile_program(one(Roof(kind, R, edge if kind in ("gable", "shed") else 0)))
    assert m.volume == pytest.approx(L * W * H + analytic_roof(kind), rel=1e-12)
    assert m.vertices[:, 2].max() == 1.5 + H + R
    mesh = trimesh.Trimesh(m.vertices, m.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent


def test_gable_faces_labels_slopes_and_azimuths():
    for edge, run, az in ((0, W / 2, {0.0, 180.0}), (1, L / 2, {90.0, 270.0})):
        m = compile_program(one(Roof("gable", R, edge)))
        kinds = sorted(s.kind for s in m.surfaces)
        assert kinds == [GROUND] + [WALL] * 4 + [ROOF] * 2  # gable ends are walls
        roofs = [s for s in m.surfaces if s.kind == ROOF]
        assert {round(s.azimuth, 9) for s in roofs} == az
        for s in roofs:
            assert s.slope == pytest.approx(math.degrees(math.atan2(R, run)), abs=1e-9)
        # minimal: 2 ground + 2x2 roof + 2x2 long walls + 2x3 pentagonal gable ends
        assert m.n_faces == 16 and m.n_vertices == 10
        pentagons = [s for s in m.surfaces if s.kind == WALL and len(s.exterior) == 5]
        assert len(pentagons) == 2


def test_shed_walls_rise_to_the_high_side_and_the_roof_looks_away_from_edge_k():
    m = compile_program(one(Roof("shed", R, 0)))
    roofs = [s for s in m.surfaces if s.kind == ROOF]
    assert len(roofs) == 1 and roofs[0].azimuth == pytest.approx(180.0)  # downhill towards edge 0 (south)
    assert roofs[0].slope == pytest.approx(math.degrees(math.atan2(R, W)))
    walls = [s for s in m.surfaces if s.kind == WALL]
    assert len(walls) == 4 and all(len(s.exterior) == 4 for s in walls)
    assert m.n_faces == 12


def test_hip_and_pyramid_face_counts_and_common_slope():
    hip = compile_program(one(Roof("hip", R)))
    slopes = [s.slope for s in hip.surfaces if s.kind == ROOF]
    assert len(slopes) == 4 and np.allclose(slopes, math.degrees(math.atan2(R, W / 2)))
    assert sorted(round(s.azimuth) for s in hip.surfaces if s.kind == ROOF) == [0, 90, 180, 270]
    pyr = compile_program(one(Roof("pyramid", R)))
    top = pyr.vertices[pyr.vertices[:, 2] == pyr.vertices[:, 2].max()]
    assert len(top) == 1 and np.allclose(top[0, :2], (L / 2, W / 2))  # apex above the centroid


def test_hip_and_pyramid_are_refused_on_a_non_convex_contour():
    for kind in ("hip", "pyramid"):
        p = one(Roof(kind, 2.0), contour=L_SHAPE)
        with pytest.raises(ProgramError, match="convex"):
            check_program(p)
        with pytest.raises(CompileError, match="convex"):
            compile_program(p)


@pytest.mark.parametrize("roof", [Roof("gable", 0.0, 0), Roof("shed", 1.0, 4), Roof("attic", 1.0), Roof("gable", math.inf, 0)])
def test_bad_roofs_are_refused_with_where(roof):
    with pytest.raises(ProgramError, match=r"layers\[0\]\.roof"):
        check_program(one(roof))


@pytest.mark.parametrize("kind,edge", [("gable", 0), ("gable", 1), ("gable", 3), ("shed", 0), ("shed", 4)])
def test_gable_and_shed_on_a_non_convex_contour(kind, edge):
    p = one(Roof(kind, 2.5, edge), contour=L_SHAPE)
    m = compile_program(p)  # the post-condition checks the volume against the cross-section integral
    shape = roof_shape(np.asarray(L_SHAPE), p.layers[0].roof)
    assert m.volume == pytest.approx(64.0 * H + roof_volume(shape), rel=1e-10)
    assert m.vertices[:, 2].max() == pytest.approx(1.5 + H + 2.5, abs=1e-12)


def test_gable_on_an_l_shape_by_hand():
    # ridge parallel to edge 0 (y = 0) at y = 5 over the whole L: the roof over the foot (y <= 4) is
    # the lower slope, the stem's part above y = 5 slopes back down to y = 10
    p = one(Roof("gable", 2.5, 0), contour=L_SHAPE)
    foot = 10 * 4 * (2.5 * 2 / 5) / 1  # mean height over 0 <= y <= 4 is 2.5 * 2 / 5
    stem_low = 4 * 1 * (2.5 * 4.5 / 5)  # 4 <= y <= 5: mean height 2.5 * 4.5 / 5
    stem_high = 4 * 5 * (2.5 / 2)  # 5 <= y <= 10: mean height 1.25
    assert compile_program(p).volume == pytest.approx(64 * H + foot + stem_low + stem_high, rel=1e-12)


def test_children_on_pitched_parents_compile_watertight():
    p = Program(0.0, (
        Layer("L1", None, 6.0, RECT, Roof("gable", 3.0, 0)),
        Layer("L2", "L1", 1.5, ((4.0, 0.0), (6.5, 0.0), (6.5, 2.5), (4.0, 2.5)), Roof("gable", 1.0, 1)),  # dormer
        Layer("L3", "L1", 8.0, ((9.0, 5.0), (11.0, 5.0), (11.0, 7.0), (9.0, 7.0)), Roof("pyramid", 2.0)),  # tower
        Layer("L4", "L1", 0.8, ((1.0, 5.5), (3.0, 5.5), (3.0, 8.0), (1.0, 8.0)), Roof("shed", 0.4, 2)),  # shed dormer
    ))
    m = compile_program(p)
    mesh = trimesh.Trimesh(m.vertices, m.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert m.vertices[:, 2].max() == pytest.approx(6.0 + 8.0 + 2.0)
    # the dormer pokes through: its front wall above the eaves is exposed, so the union is more
    # than the main house
    assert m.volume > 12 * 8 * 6 + 12 * 8 * 3 / 2
    assert m.volume == pytest.approx(roofed_volume(p), rel=1e-9)


def test_layer_solid_is_closed_and_exact_on_random_roofed_layers():
    """1,000 random layers (convex polygons for every type, L/U-like polygons for gable and shed):
    the direct construction is closed and its volume is area * h plus the roof's analytic volume;
    the top is at h + rise. Cheap checks (no boolean kernel): the full compile runs below."""
    rng = np.random.default_rng(7)
    for i in range(1000):
        kind = ("gable", "shed", "hip", "pyramid")[i % 4]
        contour = _random_contour(rng, convex=kind in ("hip", "pyramid") or i % 3 == 0)
        roof = Roof(kind, float(rng.uniform(0.5, 8.0)), int(rng.integers(len(contour))) if kind in ("gable", "shed") else 0)
        h = float(rng.uniform(2.0, 20.0))
        verts, faces, shape = layer_solid(contour, 0.0, h, roof)
        assert _closed(faces), (i, kind)
        want = Polygon(contour).area * h + roof_volume(shape)
        assert mesh_volume(verts, faces) == pytest.approx(want, rel=1e-9), (i, kind)
        assert verts[:, 2].max() == pytest.approx(h + roof.rise, rel=1e-12)


def test_random_roofed_programs_compile_with_exact_volumes():
    """200 random programs with up to three layers, roofs on any of them, through the full
    compile (its post-conditions compare the mesh volume with the cross-section integral); the
    single-layer ones are also checked against the analytic prism + roof volume."""
    rng = np.random.default_rng(11)
    for i in range(200):
        kind = ("gable", "shed", "hip", "pyramid", "flat")[i % 5]
        contour = _random_contour(rng, convex=kind in ("hip", "pyramid") or i % 2 == 0, scale=20.0, centre=(1e5, 4e5))
        roof = None if kind == "flat" else Roof(kind, float(rng.uniform(0.5, 6.0)), int(rng.integers(len(contour))) if kind in ("gable", "shed") else 0)
        layers = [Layer("L1", None, float(rng.uniform(3.0, 12.0)), contour, roof)]
        if i % 3:  # a child box inside the root, roofed or not
            poly = Polygon(contour)
            c = np.asarray(poly.centroid.coords[0])
            s = 0.2 * math.sqrt(poly.area)
            box = tuple((float(c[0] + dx), float(c[1] + dy)) for dx, dy in ((-s, -s), (s, -s), (s, s), (-s, s)))
            if poly.contains(Polygon(box)):
                croof = (None, Roof("gable", 1.0, 0), Roof("hip", 1.5))[i % 3]
                layers.append(Layer("L2", "L1", float(rng.uniform(0.5, 6.0)), box, croof))
        p = Program(float(rng.uniform(-5, 50)), tuple(layers))
        m = compile_program(p)
        if len(layers) == 1 and roof is not None:
            want = Polygon(contour).area * layers[0].h + roof_volume(roof_shape(np.asarray(contour) - contour[0], roof))
            assert m.volume == pytest.approx(want, rel=1e-8), i


def _random_contour(rng, convex: bool, scale: float = 10.0, centre=(0.0, 0.0)):
    if convex:
        n = int(rng.integers(3, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        ang += np.arange(n) * 0.35  # spread the angles: no near-duplicate vertices
        ang = np.sort(ang % (2 * np.pi))
        gaps = np.diff(np.concatenate([ang, [ang[0] + 2 * np.pi]]))
        if gaps.min() < 0.3 or gaps.max() > np.pi - 0.1:
            ang = np.linspace(0, 2 * np.pi, n, endpoint=False) + rng.uniform(0, 1)
        rx, ry = scale * rng.uniform(0.5, 1.5), scale * rng.uniform(0.5, 1.5)
        pts = np.column_stack([rx * np.cos(ang), ry * np.sin(ang)])
    else:  # an L, T or U made of axis steps, rotated
        a, b = scale * rng.uniform(0.6, 1.4), scale * rng.uniform(0.6, 1.4)
        fa, fb = rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.7)
        pts = np.array([(0, 0), (a, 0), (a, fb * b), (fa * a, fb * b), (fa * a, b), (0, b)], float)
        t = rng.uniform(0, np.pi)
        pts = pts @ np.array([[math.cos(t), math.sin(t)], [-math.sin(t), math.cos(t)]])
    pts = np.round(pts + centre, 4)
    return tuple((float(x), float(y)) for x, y in pts)


def test_snapping_merging_and_canonical_order_keep_roofs():
    p = Program(0.0, (
        Layer("L1", None, 6.0, RECT),
        Layer("L2", "L1", 3.0, RECT, Roof("gable", 2.0, 1)),
    ))
    merged = merge_redundant_layers(p)
    assert len(merged.layers) == 1 and merged.layers[0].h == 9.0 and merged.layers[0].roof == Roof("gable", 2.0, 1)
    assert compile_program(merged).volume == pytest.approx(compile_program(p).volume, rel=1e-12)
    # a child on a pitched parent is never merged away, even with the same outline
    q = Program(0.0, (Layer("L1", None, 6.0, RECT, Roof("hip", 2.0)), Layer("L2", "L1", 3.0, RECT)))
    assert merge_redundant_layers(q) is q
    # canonical order rotates the contour: the roof's edge follows its wall
    rot = RECT[2:] + RECT[:2]
    c = canonicalize(Program(0.0, (Layer("A", None, 6.0, rot, Roof("gable", 2.0, 1)),)))
    assert c.layers[0].contour == RECT and c.layers[0].roof.edge == 3
    assert compile_program(c).volume == pytest.approx(L * W * 6 + W * L * 2 / 2)
    # snapping keeps the roof and, when a vertex merges away, the wall the edge named
    near = ((0.0, 0.0), (L - 1e-4, 0.0), (L, 1e-4), (L, W), (0.0, W))
    s = snap_program(Program(0.0, (Layer("L1", None, 6.0, RECT), Layer("L2", "L1", 3.0, near, Roof("shed", 1.0, 3)))), 1e-3)
    assert s.layers[1].contour == RECT
    assert s.layers[1].roof.type == "shed" and s.layers[1].contour[s.layers[1].roof.edge] == (L, W)


def test_the_compiler_and_the_roof_fitter_share_one_definition():
    """``refine.roof_fit`` fits ``eave + rise * f``: its unit shapes are the compiler's roofs."""
    from arcpro_geo.dsl.roofgeom import unit_shape

    rng = np.random.default_rng(5)
    for i in range(60):
        kind = ("gable", "shed", "hip", "pyramid")[i % 4]
        contour = _random_contour(rng, convex=kind in ("hip", "pyramid") or i % 2 == 0)
        c = np.asarray(contour)
        roof = Roof(kind, 3.0, int(rng.integers(len(c))) if kind in ("gable", "shed") else 0)
        poly = Polygon(contour)
        lo, hi = c.min(axis=0), c.max(axis=0)
        xy = rng.uniform(lo, hi, size=(400, 2))
        xy = xy[[poly.contains(Point(p)) for p in xy]]
        ours = roof_shape(c, roof).value(xy)
        theirs = 3.0 * unit_shape(c, kind, roof.edge, xy)
        assert np.allclose(ours, theirs, atol=1e-9 * 3.0 + 1e-6), (i, kind, np.abs(ours - theirs).max())


def test_overlapping_roofed_siblings_compile_with_exact_volumes():
    """Up to three overlapping children (any roof, or flat) on a roofed parent: where the roofs and
    walls of three solids cross, the cross-section integral needs the triple-face events; every
    program compiles and passes the volume post-condition."""
    rng = np.random.default_rng(2)
    kinds = ("flat", "gable", "shed", "hip", "pyramid")

    def roof_for(contour):
        k = kinds[int(rng.integers(len(kinds)))]
        if k == "flat":
            return None
        if k in ("hip", "pyramid") and not is_convex(contour):
            k = "gable"
        return Roof(k, float(rng.uniform(0.3, 6)), int(rng.integers(len(contour))) if k in ("gable", "shed") else 0)

    compiled = 0
    for i in range(60):
        root = _random_contour(rng, convex=i % 2 == 0, scale=15.0)
        poly = Polygon(root)
        layers = [Layer("L1", None, float(rng.uniform(2, 10)), root, roof_for(root))]
        minx, miny, maxx, maxy = poly.bounds
        for _ in range(int(rng.integers(2, 4))):
            for _ in range(20):
                w, d = rng.uniform(1, 0.6 * (maxx - minx)), rng.uniform(1, 0.6 * (maxy - miny))
                x, y = rng.uniform(minx, maxx - w), rng.uniform(miny, maxy - d)
                box = tuple((round(a, 3), round(b, 3)) for a, b in ((x, y), (x + w, y), (x + w, y + d), (x, y + d)))
                if poly.contains(Polygon(box)):
                    layers.append(Layer(f"L{len(layers) + 1}", "L1", float(rng.uniform(0.5, 8)), box, roof_for(box)))
                    break
        p = Program(0.0, tuple(layers))
        m = compile_program(p)
        # exact for the program the compiler built (welded: corners within 1e-3 x the extent), close to the input
        assert m.volume == pytest.approx(roofed_volume(m.program) if any(l.pitched for l in layers) else m.volume,
                                         rel=1e-7)
        assert m.volume == pytest.approx(roofed_volume(p) if any(l.pitched for l in layers) else m.volume, rel=1e-2)
        compiled += len(layers) >= 3
    assert compiled >= 40


def test_a_section_cut_through_the_clip_box_corner_keeps_its_area():
    """A steep shed whose iso-lines run at 45°: at one height the cut passes (up to rounding)
    through a corner of the clipping box, which used to leave a spike that shapely calls invalid,
    an empty section and a false volume mismatch."""
    p = Program(35.6759, (
        Layer("L1", None, 3.0945, ((-3.2492919999999987, -8.0789), (1.5757160000000017, -3.052850000000001),
                                   (5.596556000000001, -7.073690000000001), (12.0299, -0.640346000000001),
                                   (-0.6357459999999993, 12.025299999999998), (-7.069089999999999, 5.591956),
                                   (-3.0482499999999995, 1.571116), (-8.0743, -3.2538920000000005))),
        Layer("L2", None, 11.4358, ((-4.656585999999999, 0.36486399999999897), (-2.8472079999999993, 2.375283999999999),
                                    (-5.862837999999999, 5.390913999999999), (-7.873257999999999, 3.581536))),
        Layer("L3", "L1", 10.7759, ((3.3850940000000005, -1.4445140000000007), (8.00906, 3.3804939999999988),
                                    (-0.6357459999999993, 12.025299999999998), (-5.259711999999999, 7.4013339999999985)),
              Roof("shed", 30.0, 1)),
    ))
    m = compile_program(p)
    assert m.volume == pytest.approx(roofed_volume(m.program), rel=1e-9)
    assert m.volume == pytest.approx(2859.4248870093456, rel=1e-9)


def test_roofed_volume_of_side_by_side_parts_is_the_sum_and_equals_the_whole_union():
    """Plan-disjoint groups (terrace parts sharing walls) are integrated alone; the result equals
    the integral of the whole union, and overlapping solids stay in one group."""
    from arcpro_geo.compiler.volume import _plan_groups, _solids, _union_volume

    houses = []
    for k, (roof, rise, h) in enumerate([("gable", 3.0, 6.0), ("shed", 2.0, 7.5), ("hip", 2.5, 5.0), (None, 0.0, 9.0)]):
        x0, x1 = 8.0 * k, 8.0 * (k + 1)
        houses.append(Layer(f"L{k + 1}", None, h, ((x0, 0.0), (x1, 0.0), (x1, 10.0), (x0, 10.0)),
                            Roof(roof, rise, 0) if roof else None))
    annex = Layer("L5", None, 3.0, ((4.0, 8.0), (12.0, 8.0), (12.0, 14.0), (4.0, 14.0)), Roof("shed", 1.0, 2))
    p = Program(0.0, tuple(houses) + (annex,))
    solids = _solids(p)
    assert sorted(map(sorted, _plan_groups(solids))) == [[0, 1, 4], [2], [3]]
    whole = _union_volume(solids)
    assert roofed_volume(p) == pytest.approx(whole, rel=1e-10)
    alone = sum(abs(l.area) * l.h + (roof_volume(roof_shape(np.asarray(l.contour), l.roof)) if l.pitched else 0.0)
                for l in houses[2:])
    grouped = _union_volume([solids[i] for i in (0, 1, 4)])
    assert roofed_volume(p) == pytest.approx(grouped + alone, rel=1e-10)
    assert compile_program(p).volume == pytest.approx(roofed_volume(p), rel=1e-9)


def test_gable_split_snaps_ill_conditioned_ridge_crossings():
    """A rotated, rounded non-convex gable contour (from the demo city's layout) with an edge running
    nearly along the ridge: GEOS's cut lands 5.7e-7 m off the vertex it means, which the roof
    construction refused ("unexpected vertex"). It now snaps to that vertex and compiles with an
    exact volume."""
    import json

    from arcpro_geo.dsl import loads_json

    p = loads_json(json.dumps({"ground_z": 3.904, "layers": [{"name": "L2", "parent": None, "h": 4.0039, "contour": [
        [85096.6255, 447205.5647], [85094.6683, 447205.8524], [85094.5244, 447204.8738], [85088.6529, 447205.7369],
        [85088.509, 447204.7582], [85087.5304, 447204.9021], [85087.2427, 447202.9449], [85089.2, 447202.6572],
        [85089.3438, 447203.6358], [85096.194, 447202.6289]], "roof": {"type": "gable", "rise": 2.5301, "edge": 8}}]}))
    c = np.asarray(p.layers[0].contour)
    shape = roof_shape(c - c[0], p.layers[0].roof)
    assert len(shape.points) >= len(c)
    m = compile_program(p)
    assert m.volume == pytest.approx(roofed_volume(m.program), rel=1e-9)
    assert m.volume > abs(p.layers[0].area) * p.layers[0].h  # the roof adds volume
