"""Known-answer tests for the mesh metrics (HD, Chamfer, #V/#F/#P, R_s) and the point fit."""
import numpy as np
import pytest
import trimesh
from shapely.geometry import Polygon

from arcpro_geo.metrics import (
    count_planes,
    fit_rmse,
    mesh_counts,
    mesh_distances,
    plane_labels,
    point_fit,
    sample_surface,
    success_rate,
)

L_SHAPE = Polygon([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)])


def unit_cube():
    return trimesh.creation.box([1.0, 1.0, 1.0])


def test_identical_meshes_distance_zero():
    d = mesh_distances(unit_cube(), unit_cube(), samples=2000)
    assert d.hd_m < 1e-9 and d.chamfer_l1_m < 1e-9 and d.chamfer_l2_m2 < 1e-15


@pytest.mark.parametrize("shift", [0.05, 0.3])
def test_shifted_cube_hausdorff_equals_shift(shift):
    b = unit_cube()
    b.apply_translation([shift, 0, 0])
    d = mesh_distances(unit_cube(), b, samples=4000)
    # the farthest points are on the two x-facing sides: exactly ``shift`` away
    assert d.hd_m == pytest.approx(shift, abs=1e-9)
    assert d.hd_a_to_b_m == pytest.approx(shift, abs=1e-9)
    # Chamfer: side faces (4 of 6 by area) lie in the other cube's plane except outside the
    # overlap, the +-x faces are at distance shift; the mean is strictly between 0 and shift
    assert 0 < d.chamfer_l1_m < shift
    assert d.chamfer_l2_m2 < d.hd_m**2


def test_normalisation_by_scale():
    b = unit_cube()
    b.apply_translation([0.2, 0, 0])
    d = mesh_distances(unit_cube(), b, scale=4.0, samples=1000)
    assert d.hd_unit == pytest.approx(0.05)
    assert d.hd_sq_unit == pytest.approx(0.0025)
    assert d.chamfer_l2_unit == pytest.approx(d.chamfer_l2_m2 / 16)
    with pytest.raises(ValueError):
        mesh_distances(unit_cube(), b, scale=0.0)


def test_sampling_is_deterministic_per_seed():
    a = sample_surface(unit_cube(), 100, seed=3)
    assert np.array_equal(a, sample_surface(unit_cube(), 100, seed=3))
    assert not np.array_equal(a, sample_surface(unit_cube(), 100, seed=4))


def test_counts_of_known_solids():
    box = mesh_counts(unit_cube())
    assert (box.n_vertices, box.n_faces, box.n_planes) == (8, 12, 6)
    L = mesh_counts(trimesh.creation.extrude_polygon(L_SHAPE, 1.0))
    assert (L.n_vertices, L.n_planes) == (12, 8)
    # unmerged vertices (triangle soup) must not change #V or #P
    soup = unit_cube()
    soup = trimesh.Trimesh(soup.vertices[soup.faces].reshape(-1, 3), np.arange(36).reshape(12, 3), process=False)
    assert mesh_counts(soup) == box
    # a smooth sphere: every facet is its own plane at a tight tolerance
    ico = trimesh.creation.icosphere(1)
    assert count_planes(ico) == len(ico.faces)


def test_plane_labels_ignore_degenerate_triangles():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [2, 0, 0]], float)
    f = np.array([[0, 1, 2], [0, 1, 3]])  # second is collinear: zero area
    labels = plane_labels((v, f))
    assert labels.tolist() == [0, -1]


def test_success_rate():
    assert success_rate([1, None, "x", None]) == 0.5
    with pytest.raises(ValueError):
        success_rate([])


def test_fit_on_surface_is_zero_and_offset_is_offset():
    cube = unit_cube()
    pts = sample_surface(cube, 500, seed=1)
    assert fit_rmse(pts, cube) < 1e-9
    # points on the top face pushed up by d are exactly d away
    top = pts[np.isclose(pts[:, 2], 0.5)]
    fit = point_fit(top + [0, 0, 0.07], cube)
    assert fit.rmse_m == pytest.approx(0.07) and fit.p90_m == pytest.approx(0.07)
    with pytest.raises(ValueError):
        point_fit(np.zeros((0, 3)), cube)


def test_score_and_summary_rows():
    from arcpro_geo.metrics.evaluate import score_building, summarise

    ref = unit_cube()
    pts = sample_surface(ref, 200, seed=2)
    moved = unit_cube()
    moved.apply_translation([0.1, 0, 0])
    same = score_building(unit_cube(), ref, pts, scale=2.0, samples=1000)
    off = score_building(moved, ref, pts, scale=2.0, samples=1000, with_lfd=False)
    assert same.hd_m < 1e-9 and same.lfd == 0.0 and same.fit_rmse_m < 1e-9
    assert off.hd_unit == pytest.approx(0.05) and np.isnan(off.lfd) and (off.n_faces, off.n_planes) == (12, 6)
    table = summarise([same, None, off, None])
    assert table["success_rate"] == 0.5 and table["n"] == 4
    assert table["hd_m"] == pytest.approx(0.05)
    assert np.isnan(summarise([None])["hd_m"])


def test_counts_agree_with_compiled_building_surfaces():
    from arcpro_geo.compiler import compile_program
    from arcpro_geo.dsl import Layer, Program

    program = Program(0.0, (
        Layer("L1", None, 10.0, ((0, 0), (20, 0), (20, 10), (10, 10), (10, 20), (0, 20))),
        Layer("L2", "L1", 5.0, ((2, 2), (8, 2), (8, 8), (2, 8))),
    ))
    model = compile_program(program)
    counts = mesh_counts(model)  # a BuildingModel is accepted directly
    assert (counts.n_vertices, counts.n_faces, counts.n_planes) == (model.n_vertices, model.n_faces, model.n_planes)
    assert counts.n_planes == 13  # L: 2 caps + 6 walls; tower: roof + 4 walls (its base is inside)


# ---------------------------------------------------------------- one Hausdorff, checked by brute force


def _brute_force_hausdorff(a, b, n: int = 60_000) -> float:
    """Reference HD by a different route: very dense samples of both surfaces and exhaustive
    nearest-sample search (a kd-tree gives the exact nearest sample). Its error is bounded by
    the sample spacing, far below the tolerances used here."""
    from scipy.spatial import cKDTree

    pa, _ = trimesh.sample.sample_surface(a, n, seed=11)
    pb, _ = trimesh.sample.sample_surface(b, n, seed=12)
    return float(max(cKDTree(pb).query(pa)[0].max(), cKDTree(pa).query(pb)[0].max()))


def _compiled(text: str):
    from arcpro_geo.compiler import compile_program
    from arcpro_geo.dsl import parse_program

    return compile_program(parse_program(text)).to_trimesh()


PODIUM = """Φ = SetGround(z=0.0)
L1 = CreateLayer(parent=Φ, h=10.0, c=[(0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0)])
L2 = CreateLayer(parent=L1, h=4.5, c=[(2.0, 2.0), (18.0, 2.0), (18.0, 8.0), (2.0, 8.0)])"""
SLAB = """Φ = SetGround(z=0.0)
L1 = CreateLayer(parent=Φ, h=12.0, c=[(0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0)])"""
ELL = """Φ = SetGround(z=0.0)
L1 = CreateLayer(parent=Φ, h=8.0, c=[(0.0, 0.0), (16.0, 0.0), (16.0, 6.0), (6.0, 6.0), (6.0, 14.0), (0.0, 14.0)])"""


@pytest.mark.parametrize("pair", ["box-tall", "podium-slab", "ell-slab", "cube-rotated"])
def test_hausdorff_agrees_with_brute_force(pair):
    from arcpro_geo.metrics import hausdorff

    if pair == "box-tall":
        a, b = trimesh.creation.box([2, 3, 4]), trimesh.creation.box([2, 3, 5.5])
    elif pair == "cube-rotated":
        a = unit_cube()
        b = unit_cube()
        b.apply_transform(trimesh.transformations.rotation_matrix(np.radians(30), [0, 0, 1]))
    else:
        a, b = _compiled(PODIUM if pair == "podium-slab" else ELL), _compiled(SLAB)
    ref = _brute_force_hausdorff(a, b)
    extent = float(np.ptp(np.vstack([a.vertices, b.vertices]), axis=0).max())
    assert hausdorff(a, b) == pytest.approx(ref, abs=0.01 * extent)
    if pair == "box-tall":
        assert hausdorff(a, b) == pytest.approx(0.75, abs=1e-9)  # the tops are 0.75 apart, exactly


def test_program_hausdorff_is_the_metrics_one():
    """The model's validation HD is a thin call: same value as the metrics on compiled solids."""
    from arcpro_geo.dsl import parse_program
    from arcpro_geo.metrics import hausdorff
    from arcpro_geo.model.surface import hausdorff as program_hausdorff

    a, b = parse_program(PODIUM), parse_program(SLAB)
    assert program_hausdorff(a, b, n=3000, seed=5) == hausdorff(_compiled(PODIUM), _compiled(SLAB), samples=3000, seed=5)


def test_metrics_import_nothing_above_the_core():
    import subprocess
    import sys

    code = ("import sys, arcpro_geo.metrics\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[:2] in (['arcpro_geo', p] for p in "
            "('model', 'bench', 'tiling', 'processing', 'export', 'synth')) or m == 'torch')\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def _terrace_house(open_side: bool):
    """A 6 x 8 x 10 m house at x in [0, 6] whose neighbour stands at x in [6, 12]; with
    ``open_side`` its surfaces lack the party wall at x = 6 (as a terrace's references do)."""
    box = trimesh.creation.box(extents=(6.0, 8.0, 10.0))
    box.apply_translation((3.0, 4.0, 5.0))
    if not open_side:
        return box
    keep = ~np.isclose(box.triangles_center[:, 0], 6.0)
    return trimesh.Trimesh(box.vertices, box.faces[keep], process=False)


def test_party_walls_left_out_of_both_surfaces():
    from arcpro_geo.metrics import party_wall_mask
    from arcpro_geo.metrics.mesh import PARTY_WALL_M

    ours, ref = _terrace_house(False), _terrace_house(True)
    neighbour = Polygon([(6, 0), (12, 0), (12, 8), (6, 8)])
    full = mesh_distances(ours, ref, samples=4000)
    # a point halfway up the closed party wall is 3 m from the open reference (its roof, front, back)
    assert full.hd_a_to_b_m > 2.5
    outside = mesh_distances(ours, ref, samples=4000, neighbours=neighbour)
    assert outside.hd_m < 1e-9 and outside.chamfer_l1_m < 1e-9
    # the reference has no party wall: its side is the same measure as without neighbours
    assert outside.hd_b_to_a_m == full.hd_b_to_a_m
    # without neighbours, or with none close, the samples and distances are the plain ones
    far = Polygon([(50, 0), (56, 0), (56, 8), (50, 8)])
    for kw in ({}, {"neighbours": None}, {"neighbours": far}):
        assert mesh_distances(ours, ref, samples=4000, **kw) == full
    # a wrong wall along the neighbour is still measured where it leaves the party wall's band
    moved = _terrace_house(False)
    moved.apply_scale((1.2, 1.0, 1.0))  # its east wall at x = 7.2, inside the neighbour's footprint
    assert mesh_distances(moved, ref, samples=4000, neighbours=neighbour).hd_m > 1.0
    # only walls: the roof and floor along the neighbour's edge stay
    # nor the facade at right angles beside the party wall, nor a wall farther than the band across
    pts = np.array([[6.0, 4.0, 5.0], [5.9, 4.0, 10.0], [3.0, 4.0, 5.0], [6.0 - PARTY_WALL_M - 0.05, 4.0, 5.0],
                    [5.9, 0.0, 5.0], [6.0 - PARTY_WALL_M + 0.05, 4.0, 5.0]])
    normals = np.array([[1.0, 0, 0], [0, 0, 1.0], [1.0, 0, 0], [1.0, 0, 0], [0, -1.0, 0], [-1.0, 0, 0]])
    assert party_wall_mask(pts, normals, neighbour).tolist() == [True, False, False, False, False, True]
