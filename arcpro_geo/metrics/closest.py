"""Fast point-to-surface distances for the per-building fit (:func:`~.fit.point_fit`).

The fit of every candidate of every building measures thousands of points against a low-poly
mesh; trimesh's rtree-backed closest point costs about 50 ms for 5,000 points against 30
triangles. Here Embree (through open3d's ``RaycastingScene``, one thread, float32, in a frame
centred on the mesh so the 1e5 m coordinates of a projected CRS keep their precision) finds each
point's nearest triangle, and the distance to that triangle is then computed exactly in float64.
The result equals trimesh's wherever the nearest triangle is unambiguous and differs from it by at
most float32's resolution of the building's extent (about 1e-5 m) where two triangles are equally
near; tests compare the two. Without open3d the exact trimesh path is used.
"""
from __future__ import annotations

import numpy as np


def _triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Exact distance of each point ``p[i]`` to the triangle ``(a[i], b[i], c[i])`` (all (N, 3)):
    the plane distance where the point projects inside, else the nearest of the three edges."""
    ab, bc, ca = b - a, c - b, a - c
    n = np.cross(ab, c - a)
    nn = np.linalg.norm(n, axis=1)
    unit = n / np.where(nn > 0, nn, 1.0)[:, None]
    ap, bp, cp = p - a, p - b, p - c

    def side(edge, rel):
        return np.einsum("ij,ij->i", np.cross(edge, rel), n) >= 0

    inside = (nn > 0) & side(ab, ap) & side(bc, bp) & side(ca, cp)

    def seg_sq(edge, rel):
        den = np.einsum("ij,ij->i", edge, edge)
        t = np.clip(np.einsum("ij,ij->i", rel, edge) / np.where(den > 0, den, 1.0), 0.0, 1.0)
        v = rel - t[:, None] * edge
        return np.einsum("ij,ij->i", v, v)

    edge_d = np.sqrt(np.minimum(np.minimum(seg_sq(ab, ap), seg_sq(bc, bp)), seg_sq(ca, cp)))
    return np.where(inside, np.abs(np.einsum("ij,ij->i", ap, unit)), edge_d)


def _embree_nearest(local_v: np.ndarray, faces: np.ndarray, local_p: np.ndarray) -> np.ndarray | None:
    try:
        from arcpro_geo.o3d import open3d

        o3d = open3d()
    except ImportError:
        return None
    scene = o3d.t.geometry.RaycastingScene(nthreads=1)
    scene.add_triangles(o3d.core.Tensor(local_v.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    hit = scene.compute_closest_points(o3d.core.Tensor(local_p.astype(np.float32)), nthreads=1)
    ids = hit["primitive_ids"].numpy().astype(np.int64)
    if len(ids) != len(local_p) or (ids < 0).any() or (ids >= len(faces)).any():
        return None
    return ids


def fast_point_to_surface(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """Unsigned distance of each point to the triangle mesh ``(vertices, faces)``, or None where
    the fast path is unavailable (no open3d, no faces) and the caller should use the exact one."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    p = np.asarray(points, dtype=np.float64)
    if len(f) == 0 or len(p) == 0:
        return None
    origin = v.mean(axis=0)
    lv, lp = v - origin, p - origin
    ids = _embree_nearest(lv, f, lp)
    if ids is None:
        return None
    tri = f[ids]
    return _triangle_distance(lp, lv[tri[:, 0]], lv[tri[:, 1]], lv[tri[:, 2]])
