"""Baselines on a noisy box with known answers, failure as None, and determinism."""
import numpy as np
import pytest
import trimesh
from shapely.geometry import Polygon

from arcpro_geo.metrics import mesh_counts, mesh_distances, success_rate
from arcpro_geo.bench.baselines import (BASELINES, detect_planes, footprint_lod1_baseline, hull_extrusion_baseline,
                                       obb_baseline, outline, ransac_baseline)

FOOTPRINT = Polygon([(-10, -6), (10, -6), (10, 6), (-10, 6)])


def _box():
    box = trimesh.creation.box([20.0, 12.0, 8.0])
    box.apply_translation([0, 0, 4.0])
    return box


@pytest.fixture(scope="module")
def noisy_box_points():
    pts = trimesh.sample.sample_surface(_box(), 1500, seed=0)[0]
    pts = pts[pts[:, 2] > 1e-6]  # airborne: no points on the bottom face
    return pts + np.random.default_rng(0).normal(0.0, 0.05, pts.shape)


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_baselines_recover_a_noisy_box(name, noisy_box_points):
    mesh = BASELINES[name](noisy_box_points, footprint=FOOTPRINT if name == "footprint-lod1" else None, ground_z=0.0)
    assert mesh is not None and mesh.is_watertight and mesh.volume > 0
    d = mesh_distances(mesh, _box(), samples=2000)
    assert d.hd_m < 0.6  # metres, on a 20 x 12 x 8 m box with 5 cm noise
    assert mesh.volume == pytest.approx(_box().volume, rel=0.06)


def test_obb_of_rotated_box_is_eight_vertices(noisy_box_points):
    rot = trimesh.transformations.rotation_matrix(np.radians(30), [0, 0, 1])
    pts = trimesh.transform_points(noisy_box_points, rot)
    m = obb_baseline(pts, ground_z=0.0)
    assert (mesh_counts(m).n_vertices, mesh_counts(m).n_planes) == (8, 6)
    full = obb_baseline(pts, upright=False)
    assert full is not None and full.is_watertight


def test_footprint_lod1_uses_footprint_and_percentile(noisy_box_points):
    m = footprint_lod1_baseline(noisy_box_points, footprint=FOOTPRINT, ground_z=0.0, roof_percentile=100.0)
    assert mesh_counts(m).n_vertices == 8
    assert m.bounds[1, 2] == pytest.approx(noisy_box_points[:, 2].max())
    default = footprint_lod1_baseline(noisy_box_points, footprint=FOOTPRINT, ground_z=0.0)
    import shapely

    p = noisy_box_points
    inside = p[shapely.contains_xy(FOOTPRINT.buffer(1e-6), p[:, 0], p[:, 1]) & (p[:, 2] > 0)]
    assert default.bounds[1, 2] == pytest.approx(np.percentile(inside[:, 2], 70.0))  # 3dfier's 70th
    low = footprint_lod1_baseline(noisy_box_points, footprint=FOOTPRINT, ground_z=0.0, roof_percentile=10.0)
    assert low.bounds[1, 2] < m.bounds[1, 2]
    # an L-shaped footprint stays L-shaped (the hull extrusion of the same points is convex)
    ell = Polygon([(-10, -6), (10, -6), (10, 0), (0, 0), (0, 6), (-10, 6)])
    assert footprint_lod1_baseline(noisy_box_points, footprint=ell, ground_z=0.0).volume < 0.8 * default.volume
    with pytest.raises(ValueError, match="needs the building's footprint"):
        footprint_lod1_baseline(noisy_box_points, ground_z=0.0)


def test_footprint_of_pieces_a_centimetre_apart_is_one_outline(noisy_box_points):
    """A reference whose ground surfaces union to pieces 1 cm apart (199 of Den Haag's 844) is one
    building: the LOD1 gets the whole of it, as ``arcpro run``'s tiling merges it, not the largest
    piece; pieces metres apart still give the largest."""
    from shapely.geometry import MultiPolygon

    whole = footprint_lod1_baseline(noisy_box_points, footprint=FOOTPRINT, ground_z=0.0)
    minx, miny, maxx, maxy = FOOTPRINT.bounds
    mid = (minx + maxx) / 2
    pieces = MultiPolygon([Polygon([(minx, miny), (mid - 0.005, miny), (mid - 0.005, maxy), (minx, maxy)]),
                           Polygon([(mid + 0.005, miny), (maxx, miny), (maxx, maxy), (mid + 0.005, maxy)])])
    merged = footprint_lod1_baseline(noisy_box_points, footprint=pieces, ground_z=0.0)
    assert merged.volume == pytest.approx(whole.volume, rel=1e-3)
    apart = MultiPolygon([Polygon([(minx, miny), (mid - 2, miny), (mid - 2, maxy), (minx, maxy)]),
                          Polygon([(mid + 1, miny), (maxx, miny), (maxx, maxy), (mid + 1, maxy)])])
    assert footprint_lod1_baseline(noisy_box_points, footprint=apart, ground_z=0.0).volume < 0.6 * whole.volume


def test_hull_extrusion_ignores_footprints_and_uses_the_hull(noisy_box_points):
    a = hull_extrusion_baseline(noisy_box_points, ground_z=0.0)
    b = hull_extrusion_baseline(noisy_box_points, footprint=Polygon([(0, 0), (1, 0), (1, 1)]), ground_z=0.0)
    assert np.array_equal(a.vertices, b.vertices)
    inside = noisy_box_points[noisy_box_points[:, 2] > 0]
    assert a.bounds[1, 2] == pytest.approx(np.percentile(inside[:, 2], 90.0))


def test_outline_options():
    pts = np.array([[0, 0, 0], [4, 0, 0], [4, 4, 0], [0, 4, 0], [1, 1, 0]], float)
    assert outline(pts).area == pytest.approx(16.0)
    assert outline(pts, footprint=[(0, 0), (2, 0), (2, 2), (0, 2)]).area == pytest.approx(4.0)
    assert outline(np.zeros((5, 3))) is None
    with pytest.raises(ValueError):
        outline(pts, hull="alpha")


def test_failures_are_none():
    few = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 1.0]])
    assert all(f(few, footprint=FOOTPRINT) is None for f in BASELINES.values())
    flat_line = np.column_stack([np.linspace(0, 10, 50), np.zeros(50), np.zeros(50)])
    assert obb_baseline(flat_line) is None and hull_extrusion_baseline(flat_line) is None
    with pytest.raises(ValueError):
        obb_baseline(np.zeros((10, 2)))


def test_ransac_is_deterministic_and_degrades_when_sparse(noisy_box_points):
    a = ransac_baseline(noisy_box_points, ground_z=0.0, seed=5)
    b = ransac_baseline(noisy_box_points, ground_z=0.0, seed=5)
    assert np.array_equal(a.vertices, b.vertices)
    planes = detect_planes(noisy_box_points, distance_m=0.3, seed=1)
    roofish = [p for p in planes if abs(p[0][2]) > 0.9]
    assert roofish and abs(roofish[0][1] / roofish[0][0][2]) == pytest.approx(8.0, abs=0.2)
    # 12 scattered, very noisy points: detection finds no supported roof plane on most draws
    rng = np.random.default_rng(3)
    outcomes = []
    for k in range(10):
        sparse = noisy_box_points[rng.choice(len(noisy_box_points), 12, replace=False)]
        outcomes.append(ransac_baseline(sparse + rng.normal(0, 0.5, sparse.shape), ground_z=0.0, seed=k))
    assert success_rate(outcomes) < success_rate([a, b])
