"""Roots standing side by side (a terrace split along its party walls, a house with a lower annex)
are joined along their shared walls in the walls' own plane (arcpro_geo.compiler.stitch), not by a
3D boolean: rotated off the axes, the boolean kept a zero-thickness fold of both walls wherever a
pitched roof's side wall met a lower neighbour (val3dity 306/303), and a 4 mm jog in a real Delft
footprint gave a wall ring that ran up and back down through the same corner (104)."""
from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from shapely.geometry import LinearRing, Polygon

from arcpro_geo.compiler import WALL, compile_program, expected_volume
from arcpro_geo.dsl import Layer, Program, Roof, check_program

from validators import invalid_features, run_val3dity

X0, Y0 = 85_000.0, 447_000.0


def _rotated(layers, angle: float, ox: float = X0, oy: float = Y0):
    ca, sa = math.cos(angle), math.sin(angle)
    return tuple(Layer(l.name, l.parent, l.h, tuple((ox + x * ca - y * sa, oy + x * sa + y * ca) for x, y in l.contour), l.roof)
                 for l in layers)


def _surface_polygon_2d(model, s):
    """The surface's exterior in its plane's 2D frame, with the plane (unit normal, offset)."""
    pts = model.vertices[list(s.exterior)]
    o = pts.mean(axis=0)
    n = np.zeros(3)
    for a, b in zip(pts, np.roll(pts, -1, axis=0)):  # Newell's normal
        n += np.cross(a - o, b - o)
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return n, float(n @ o), e1, e2


def assert_no_folds(model) -> None:
    """No two surfaces lie in the same plane facing opposite ways over a common area (a fold of
    zero thickness: closed and manifold, but no valid solid)."""
    planes = [_surface_polygon_2d(model, s) for s in model.surfaces]
    for i, (ni, di, e1, e2) in enumerate(planes):
        for j in range(i + 1, len(planes)):
            nj, dj = planes[j][:2]
            if ni @ nj > -1 + 1e-6 or abs(di + dj) > 1e-6:
                continue
            o = model.vertices[list(model.surfaces[i].exterior)].mean(axis=0)
            poly = [Polygon((model.vertices[list(model.surfaces[k].exterior)] - o) @ np.column_stack([e1, e2]))
                    for k in (i, j)]
            overlap = poly[0].buffer(0).intersection(poly[1].buffer(0)).area
            assert overlap < 1e-6, f"surfaces {i} and {j} fold onto each other over {overlap:.3f} m2"


def assert_rings_simple(model) -> None:
    """No ring passes the same point twice (by coordinates) or crosses itself in its plane."""
    for s in model.surfaces:
        n, _, e1, e2 = _surface_polygon_2d(model, s)
        for ring in (s.exterior, *s.holes):
            pts = model.vertices[list(ring)]
            assert len({tuple(np.round(q, 6)) for q in pts}) == len(ring), f"ring {ring} passes a point twice"
            assert LinearRing((pts - pts[0]) @ np.column_stack([e1, e2])).is_simple, f"ring {ring} crosses itself"


def _shared_wall_area(model, a, b) -> float:
    """Total area of the wall surfaces lying in the vertical plane through plan points ``a``, ``b``."""
    a, b = np.asarray(a), np.asarray(b)
    u = (b - a) / np.linalg.norm(b - a)
    n = np.array([u[1], -u[0]])
    total = 0.0
    for s in model.surfaces:
        pts = model.vertices[list(s.exterior)]
        if s.kind != WALL or np.abs((pts[:, :2] - a) @ n).max() > 1e-6:
            continue
        total += Polygon(np.column_stack([(pts[:, :2] - a) @ u, pts[:, 2]])).area
    return total


@pytest.mark.parametrize("angle", [0.0, 0.1, 1.0, 2.3])
def test_shed_root_beside_a_lower_flat_root_keeps_only_its_exposed_side_wall(angle, caplog):
    # L1 flat, 6.79 m; L2 beside it, a shed rising from 9.79 m at its eaves (edge 0, y = 0) to
    # 11.54 m at y = depth: along the shared wall, L2's side wall above L1's roof is all that stays.
    depth, h1, h2, rise = 13.85, 6.78858798883204, 9.789477892512927, 1.7460104182041687
    l1 = Layer("L1", None, h1, ((0.0, 0.0), (14.5, 0.0), (14.5, depth), (0.0, depth)))
    l2 = Layer("L2", None, h2, ((-4.16, 0.0), (0.0, 0.0), (0.0, depth), (-4.16, depth)), Roof("shed", rise, 0))
    p = Program(3.0, _rotated((l1, l2), angle))
    check_program(p)
    with caplog.at_level(logging.DEBUG, logger="arcpro_geo.compiler.compile"):
        m = compile_program(p)
    assert not [r for r in caplog.records if "stitching" in r.getMessage()], "the stitched union fell back"
    assert m.volume == pytest.approx(expected_volume(m.program), rel=1e-9)
    assert_rings_simple(m)
    assert_no_folds(m)
    a, b = p.layers[0].contour[0], p.layers[0].contour[3]
    exposed = depth * (h2 + 0.5 * rise - h1)  # L2's roof line rises linearly along the shared wall
    assert _shared_wall_area(m, a, b) == pytest.approx(exposed, rel=1e-9)


def test_a_gable_end_above_a_lower_gable_neighbour_with_crossing_roof_lines():
    # L2's gable runs across the shared wall, so its roof line there is a triangle that crosses
    # L1's (higher) eaves twice: both walls keep parts, cut where the roof lines cross.
    l1 = Layer("L1", None, 6.0, ((0.0, 0.0), (10.0, 0.0), (10.0, 9.0), (0.0, 9.0)), Roof("shed", 1.0, 0))
    l2 = Layer("L2", None, 5.0, ((10.0, 0.0), (18.0, 0.0), (18.0, 9.0), (10.0, 9.0)), Roof("gable", 4.0, 0))
    p = Program(0.0, _rotated((l1, l2), 0.7))
    check_program(p)
    m = compile_program(p)
    assert m.volume == pytest.approx(expected_volume(m.program), rel=1e-9)
    assert_rings_simple(m)
    assert_no_folds(m)
    # L1's wall on the shared line: 6 m at y=0 rising to 7 m at y=9; L2's roof line there: 5 m at
    # the eaves up to 9 m at the ridge (y=4.5). What sticks out of either is the exposed area.
    y = np.linspace(0.0, 9.0, 90_001)
    t1 = 6.0 + y / 9.0
    t2 = 5.0 + 4.0 * (1 - np.abs(y - 4.5) / 4.5)
    exposed = float(np.trapezoid(np.abs(t1 - t2), y))
    a, b = p.layers[1].contour[0], p.layers[1].contour[3]
    assert _shared_wall_area(m, a, b) == pytest.approx(exposed, rel=1e-4)


def test_a_millimetre_jog_in_a_real_footprint_where_two_roofed_parts_meet():
    # a Delft building (BGT) split into a gable house and a shed annex; its outline has a 4 mm jog
    # where the parts meet, which once gave a wall ring passing the same corner twice (val3dity 104)
    p = Program(0.37, (
        Layer("L1", None, 5.345353977866364, ((84899.605, 447604.759), (84904.193, 447598.301), (84904.263, 447598.351),
                                               (84904.26546357671, 447598.3475228948), (84907.273, 447600.483),
                                               (84902.702, 447606.958)), Roof("gable", 3.1224934145445427, 5)),
        Layer("L2", None, 2.1184338856093294, ((84904.26546357671, 447598.3475228948), (84906.227, 447595.579),
                                                (84909.232, 447597.708), (84907.273, 447600.483)), Roof("shed", 1.6962459504205538, 0)),
    ))
    m = compile_program(p)
    assert_rings_simple(m)
    assert_no_folds(m)
    assert m.volume == pytest.approx(expected_volume(m.program), rel=1e-9)


def assert_stitched_valid_solids(programs, val3dity, tmp_path, caplog, crs: str = "EPSG:7415") -> None:
    """Every program compiles by stitching (no boolean fallback) into a solid of the exact volume,
    with simple rings and no folds, which val3dity accepts."""
    from arcpro_geo.export.cityjson import write_cityjson
    from arcpro_geo.export.records import BuildingRecord, CityMeta

    with caplog.at_level(logging.DEBUG, logger="arcpro_geo.compiler.compile"):
        records = [BuildingRecord(id=f"b{i}", program=p, model=compile_program(p, f"b{i}")) for i, p in enumerate(programs)]
    fell_back = [r.getMessage() for r in caplog.records if "stitching" in r.getMessage()]
    assert not fell_back, fell_back[:3]
    for r in records:
        assert r.model.volume == pytest.approx(expected_volume(r.model.program), rel=1e-9)
        assert_rings_simple(r.model)
        assert_no_folds(r.model)
    path = tmp_path / "stitched.city.json"
    write_cityjson(records, CityMeta(crs=crs), path)
    assert invalid_features(run_val3dity(val3dity, path, tmp_path)) == {}


def _checked(layers, rng, ground: float):
    """``layers`` rotated to a random angle and place, or None where the program breaks a rule."""
    p = Program(ground, _rotated(layers, rng.uniform(0, 2 * np.pi), X0 + rng.uniform(0, 100), Y0 + rng.uniform(0, 100)))
    try:
        check_program(p)
    except ValueError:
        return None
    return p


def _roof(rng, kinds, rise):
    kind = kinds[rng.integers(0, len(kinds))]
    return None if kind == "flat" else Roof(kind, float(rng.uniform(*rise)), int(rng.integers(0, 4)) if kind in ("shed", "gable") else 0)


def _terraces(seed: int, n: int, children: bool = False):
    """``n`` rotated rows of 2-3 side-by-side roots, each flat or with a random roof; with
    ``children``, most roots (then flat) carry a roofed child, some standing on the shared wall."""
    rng = np.random.default_rng(seed)
    kinds = ("flat", "gable", "hip", "shed", "pyramid")
    out = []
    while len(out) < n:
        w, d, k = rng.uniform(8, 30), rng.uniform(6, 14), int(rng.integers(2, 4))
        xs = [0.0, *np.sort(rng.uniform(0.2, 0.8, k - 1)) * w, w]
        layers = []
        for i in range(k):
            child = children and rng.random() < 0.6
            roof = None if child else _roof(rng, kinds, (0.5, 5))
            c = ((xs[i], 0.0), (xs[i + 1], 0.0), (xs[i + 1], d), (xs[i], d))
            layers.append(Layer(f"L{i + 1}", None, float(rng.uniform(3, 10)), tuple((float(a), float(b)) for a, b in c), roof))
            if child:
                x0 = xs[i] if rng.random() < 0.5 else xs[i] + 0.3 * (xs[i + 1] - xs[i])
                x1 = min(xs[i + 1], x0 + 0.7 * (xs[i + 1] - xs[i]))
                y0, y1 = rng.uniform(0, 0.3 * d), rng.uniform(0.6 * d, d)
                layers.append(Layer(f"C{i + 1}", f"L{i + 1}", float(rng.uniform(2, 5)),
                                    ((x0, y0), (x1, y0), (x1, y1), (x0, y1)), _roof(rng, kinds, (0.5, 3))))
        if (p := _checked(layers, rng, 3.0)) is not None:
            out.append(p)
    return out


def test_rotated_terraces_are_valid_solids_for_val3dity(val3dity, tmp_path, caplog):
    programs = _terraces(1, 80) + _terraces(2, 40, children=True)  # before stitching, 4 of the first 80 were invalid (306, 303)
    assert_stitched_valid_solids(programs, val3dity, tmp_path, caplog)


def test_a_stitch_that_fails_falls_back_to_the_boolean_union(monkeypatch):
    import arcpro_geo.compiler.compile as compile_module
    from arcpro_geo.compiler import CompileError

    def fail(*args):
        raise CompileError("stitch_failed", "forced")

    monkeypatch.setattr(compile_module, "stitch_groups", fail)
    l1 = Layer("L1", None, 6.0, ((0.0, 0.0), (10.0, 0.0), (10.0, 9.0), (0.0, 9.0)))
    l2 = Layer("L2", None, 4.0, ((10.0, 0.0), (18.0, 0.0), (18.0, 9.0), (10.0, 9.0)))
    p = Program(0.0, (l1, l2))  # axis-aligned flat roots: the boolean union is valid here
    m = compile_program(p)
    assert m.volume == pytest.approx(6.0 * 90 + 4.0 * 72, rel=1e-9)
    assert_no_folds(m)


def _corner_annexes(seed: int, n: int):
    """``n`` rotated buildings of two roots meeting along an L-shaped party wall: a rectangle cut
    out of one corner of a block (a lower wing, a taller corner house) and the L-shaped rest, each
    flat or roofed (the L only with roofs that a reflex corner allows), eave heights often equal."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        w, d = rng.uniform(8, 25), rng.uniform(6, 15)
        a, b = rng.uniform(0.25, 0.75) * w, rng.uniform(0.25, 0.75) * d
        cx, cy = (0.0, w - a)[int(rng.integers(0, 2))], (0.0, d - b)[int(rng.integers(0, 2))]
        box = Polygon([(cx, cy), (cx + a, cy), (cx + a, cy + b), (cx, cy + b)])
        rest = Polygon([(0, 0), (w, 0), (w, d), (0, d)]).difference(box)
        rings = [tuple((float(x), float(y)) for x, y in LinearRing(g.exterior.coords).coords[:-1])
                 for g in (rest, box)]
        rings = [r if LinearRing(r).is_ccw else r[::-1] for r in rings]
        h1 = float(rng.uniform(3, 9))
        h2 = h1 if rng.random() < 0.4 else float(rng.uniform(3, 9))
        layers = (Layer("L1", None, h1, rings[0], _roof(rng, ("flat", "gable", "shed"), (0.5, 4))),
                  Layer("L2", None, h2, rings[1], _roof(rng, ("flat", "gable", "hip", "shed", "pyramid"), (0.5, 4))))
        if (p := _checked(layers, rng, 0.0)) is not None:
            out.append(p)
    return out


def test_roots_meeting_along_an_l_shaped_wall_are_stitched_and_valid(val3dity, tmp_path, caplog):
    """Both walls of an L contact are cut; where the two cuts meet (the L's inner corner) the
    pieces share the welded corner vertex. The stitch looked cut corners up by position among
    every vertex, welded duplicates included, and could take a duplicate a few picometres nearer
    than the one the neighbouring triangles used: the solid was open, the boolean fallback kept a
    fold (val3dity 303) on 1 to 3 in 432 such programs at small rotations."""
    l1 = Layer("L1", None, 5.0, ((10.0, 0.0), (10.0, 3.0), (4.0, 3.0), (4.0, 8.0), (0.0, 8.0), (0.0, 0.0)), Roof("gable", 2.5, 2))
    l2 = Layer("L2", None, 5.0, ((4.0, 3.0), (10.0, 3.0), (10.0, 8.0), (4.0, 8.0)), Roof("shed", 2.0, 2))
    # one of the failing cases: the gable's end wall and the shed's high side cross on one wall
    programs = [Program(0.0, _rotated((l1, l2), 1.1, 85_000.0, 446_000.0))] + _corner_annexes(3, 120)
    assert_stitched_valid_solids(programs, val3dity, tmp_path, caplog)


def test_a_flat_triangle_in_a_shared_wall_is_dropped_not_split(val3dity, tmp_path, caplog):
    """Five fitted parts of a real Delft building (a corner box among straight cuts, outline jogs of
    a few centimetres): one triangle of the stitched walls had its third vertex on one of its own
    edges. Splitting that edge there gave an edge of no length, the stitch gave up and the boolean
    union kept a fold (val3dity 303); the flat triangle is dropped instead and the edge of the
    neighbour across it is split, which closes the solid."""
    import json
    from pathlib import Path

    from arcpro_geo.dsl import program_from_json

    doc = json.loads((Path(__file__).parent / "fixtures" / "delft_five_parts_flat_triangle.json").read_text())
    assert_stitched_valid_solids([program_from_json(doc)], val3dity, tmp_path, caplog, crs="EPSG:28992")


def test_a_corner_on_a_neighbours_edge_to_rounding_still_shares_the_wall(val3dity, tmp_path, caplog):
    """Five fitted parts of a real Delft building (corner boxes among straight cuts): the corner
    where two lower parts meet lies on the taller part's edge only to 1e-11 m. Intersecting the
    outlines' boundaries, GEOS returned points there, not the shared stretch: that wall was not cut,
    both solids kept it, the stitch found the solid open and the boolean union kept a fold (val3dity
    306). The shared stretches are now found edge against edge, within the stitch's tolerance."""
    import json
    from pathlib import Path

    from arcpro_geo.compiler.parts import shared_lines as _shared_lines
    from arcpro_geo.dsl import program_from_json

    a = Polygon([(0, 0), (4, 0), (4, 3), (0, 3)])
    b = Polygon([(0, 3), (2, 3 + 1e-11), (2, 6), (0, 6)])  # its corner a hair off a's top edge
    assert b.boundary.intersection(a.boundary).length < 1.0  # what GEOS sees: not the whole 2 m stretch
    assert len(_shared_lines(a, b, 1e-3, 1e-8)) == 1 and not _shared_lines(a, Polygon([(0, 3.1), (2, 3.1), (2, 6), (0, 6)]), 1e-3, 1e-8)
    doc = json.loads((Path(__file__).parent / "fixtures" / "delft_shared_wall_off_by_rounding.json").read_text())
    prog = program_from_json(doc)
    with caplog.at_level(logging.DEBUG, logger="arcpro_geo.compiler.compile"):
        model = compile_program(prog, "b")
    assert not [r.getMessage() for r in caplog.records if "stitching" in r.getMessage()]
    # the parts touch and do not overlap: the union's volume is the sum of theirs, each compiled alone
    # (the exact integral differs from both by 1e-5 here: two sheds' near-eave corners, 0.1 mm up)
    alone = sum(compile_program(Program(prog.ground_z, (layer,))).volume for layer in prog.layers)
    assert model.volume == pytest.approx(alone, rel=1e-9)
    assert_rings_simple(model)
    assert_no_folds(model)
    from arcpro_geo.export.cityjson import write_cityjson
    from arcpro_geo.export.records import BuildingRecord, CityMeta

    path = tmp_path / "shared.city.json"
    write_cityjson([BuildingRecord(id="b", program=prog, model=model)], CityMeta(crs="EPSG:28992"), path)
    assert invalid_features(run_val3dity(val3dity, path, tmp_path)) == {}


def test_roots_sharing_a_wall_to_rounding_are_one_part(val3dity, tmp_path, caplog):
    """Six fitted parts of a demo building: a lower flat part's wall lies along the hipped main
    house's wall, its corners on that wall only to rounding. Their polygons' intersection was a
    point, so the two were taken for roots that only touch and written as two BuildingParts sharing
    a wall (val3dity 601, overlapping parts). The shared stretch is found edge against edge: one part."""
    import json
    from pathlib import Path

    from arcpro_geo.compiler.parts import part_programs
    from arcpro_geo.compiler.compile import program_tolerance
    from arcpro_geo.dsl import program_from_json

    prog = program_from_json(json.loads((Path(__file__).parent / "fixtures" / "demo_parts_sharing_a_wall_to_rounding.json").read_text()))
    assert len(part_programs(prog, program_tolerance(prog))) == 1
    assert_stitched_valid_solids([prog], val3dity, tmp_path, caplog, crs="EPSG:28992")


@pytest.mark.timeout(60)
def test_t_junction_splits_that_feed_each_other_are_refused_not_looped_on():
    """A six-part Delft building (2 m2 parts allowed): near-collinear slivers within eps of each
    other made every split of a T-junction create another, and the compile never returned (the
    run hung on that building). The splitting has a budget: past it the stitch is refused
    (``stitch_failed``), and the run takes the parts search's step before."""
    import json
    from pathlib import Path
    from types import SimpleNamespace

    from arcpro_geo.compiler.errors import CompileError
    from arcpro_geo.compiler.stitch import _split_t_junctions

    case = json.loads((Path(__file__).parent / "fixtures" / "delft_stitch_t_junction_cycle.json").read_text())
    asm = SimpleNamespace(vertices=np.asarray(case["vertices"], dtype=np.float64),
                          tris=[tuple(t) for t in case["tris"]])
    with pytest.raises(CompileError) as e:
        _split_t_junctions(asm, case["eps"])
    assert e.value.reason == "stitch_failed" and "does not end" in e.value.message


def test_the_t_junction_prefilter_changes_nothing(monkeypatch):
    """The stitch clears most triangles of T-junctions at once (``_clean_triangles``) instead of
    one by one: on stitched terraces (parts with and without children, several roofs, rotated off
    the axes) and on the Delft case whose splits never end, both ways give the same triangles, in
    the same order, or the same refusal."""
    import copy
    import json
    from pathlib import Path
    from types import SimpleNamespace

    from arcpro_geo.compiler import stitch
    from arcpro_geo.compiler.errors import CompileError

    plain = stitch._split_t_junctions
    compared = []

    def both(asm, eps, prefilter=True):
        ref = SimpleNamespace(vertices=asm.vertices.copy(), tris=copy.copy(asm.tris))
        plain(ref, eps, prefilter=False)
        plain(asm, eps)
        assert asm.tris == ref.tris
        compared.append(sum(stitch._clean_triangles(asm.vertices, np.asarray([t[:3] for t in asm.tris]), eps)))

    monkeypatch.setattr(stitch, "_split_t_junctions", both)
    for p in _terraces(1, 30) + _terraces(2, 20, children=True):
        compile_program(p)
    assert len(compared) >= 40 and sum(compared) > 0
    case = json.loads((Path(__file__).parent / "fixtures" / "delft_stitch_t_junction_cycle.json").read_text())
    messages = []
    for prefilter in (False, True):
        asm = SimpleNamespace(vertices=np.asarray(case["vertices"], dtype=np.float64), tris=[tuple(t) for t in case["tris"]])
        with pytest.raises(CompileError) as e:
            plain(asm, case["eps"], prefilter=prefilter)
        messages.append(e.value.message)
    assert messages[0] == messages[1]
