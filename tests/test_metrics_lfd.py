"""Light Field Distance: group structure, descriptor invariances and the ranking of known pairs."""
import numpy as np
import pytest
import trimesh
from shapely.geometry import Polygon

from arcpro_geo.metrics.lfd import (
    descriptor_distance,
    fourier_magnitudes,
    icosahedral_rotations,
    light_field_descriptor,
    render_silhouette,
    view_permutations,
    zernike_magnitudes,
)


def _rotated(mesh, matrix):
    m = mesh.copy()
    t = np.eye(4)
    t[:3, :3] = matrix
    m.apply_transform(t)
    return m


@pytest.fixture(scope="module")
def shapes():
    meshes = {
        "box": trimesh.creation.box([10, 8, 6]),
        "stretched": trimesh.creation.box([11, 8, 6]),
        "L": trimesh.creation.extrude_polygon(Polygon([(0, 0), (10, 0), (10, 4), (4, 4), (4, 8), (0, 8)]), 6.0),
        "tower": trimesh.creation.box([2, 2, 30]),
    }
    z33 = trimesh.transformations.rotation_matrix(np.radians(33), [0, 0, 1])[:3, :3]
    meshes["L_rot_z33"] = _rotated(meshes["L"], z33)
    meshes["L_rot_group"] = _rotated(meshes["L"], icosahedral_rotations()[17])
    meshes["box_moved_scaled"] = trimesh.creation.box([20, 16, 12]).apply_translation([100, -50, 7])
    return {k: light_field_descriptor(m) for k, m in meshes.items()}


def test_icosahedral_group():
    rots = icosahedral_rotations()
    assert rots.shape == (60, 3, 3)
    assert np.allclose(np.einsum("kij,kil->kjl", rots, rots), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(rots), 1.0)
    perms = view_permutations()
    assert len({tuple(p) for p in perms}) == 60  # the action on the 10 view axes is faithful


def test_descriptors_are_in_plane_rotation_and_mirror_invariant():
    img = np.zeros((128, 128), bool)
    img[30:90, 40:70] = True
    for other in (np.rot90(img), img[:, ::-1]):
        assert np.allclose(zernike_magnitudes(img), zernike_magnitudes(other), atol=1e-9)
        assert np.allclose(fourier_magnitudes(img), fourier_magnitudes(other), atol=1e-2)
    assert not fourier_magnitudes(np.zeros((64, 64), bool)).any()


def test_silhouette_of_cube_face_on():
    cube = trimesh.creation.box([1, 1, 1])
    v = np.asarray(cube.vertices) / np.sqrt(0.75)
    img = render_silhouette(v, np.asarray(cube.faces), np.array([0.0, 0.0, 1.0]), 128)
    side = 128 / np.sqrt(3)  # the square's side in pixels
    assert abs(img.sum() - side**2) / side**2 < 0.05


def test_identity_and_similarity_invariance(shapes):
    assert descriptor_distance(shapes["box"], shapes["box"]) == 0.0
    # translation and uniform scale are normalised away
    assert descriptor_distance(shapes["box"], shapes["box_moved_scaled"]) < 0.5
    # symmetric
    assert descriptor_distance(shapes["L"], shapes["box"]) == pytest.approx(descriptor_distance(shapes["box"], shapes["L"]))


def test_ranking_of_known_pairs(shapes):
    d = lambda a, b: descriptor_distance(shapes[a], shapes[b])  # noqa: E731
    assert d("box", "stretched") < d("box", "L") < d("box", "tower")
    # rotated copies: a rotation in the search is matched up to rasterisation noise; any other
    # rotation is matched to within the camera-set spacing, still far below a different shape
    assert d("L", "L_rot_group") < 0.1 * d("box", "L")
    assert d("L", "L_rot_z33") < 0.3 * d("box", "L")
