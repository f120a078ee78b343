"""Baselines run on exactly the inputs ArcPro gets: an (N, 3) point array, optionally a footprint
polygon and a ground height. Each returns a closed ``trimesh.Trimesh`` in the points' frame, or
None when it cannot produce one (that None is what the success rate R_s counts).

- ``obb_baseline``: the cuboid-abstraction end of the spectrum. By default an *upright* oriented
  box (minimum-area rectangle of the outline in xy, ground to the highest point), because
  buildings stand on the ground; ``upright=False`` gives trimesh's full 3D oriented box.
- ``hull_extrusion_baseline`` (``hull-extrusion``): the points' 2D convex hull (or a concave
  hull) extruded from the ground to the 90th percentile of the heights: an LOD1 block built from
  the points alone, without any footprint. It is *not* what 3dfier does.
- ``footprint_lod1_baseline`` (``footprint-lod1``): what 3dfier does for LOD1: the real footprint
  polygon extruded from the ground to the 70th percentile of the heights of its points (3dfier's
  default roof percentile for buildings). It needs a footprint: where a dataset has none it is
  not run (and the tables say so).
- ``ransac_baseline``: plane detection and assembly, the family of PolyFit/KSR/City3D: planes by
  iterative RANSAC (seeded, with open3d normals) with the paper's detection parameters (1.5 m, 10
  supporting points, 40° normal agreement), roof planes (normal within ~70° of vertical) kept;
  the outline is split among them by the 2D Voronoi cells of their inliers; each region becomes a
  prism from the ground up to its plane, and the prisms are unioned (manifold3d). On sparse points
  the normals and the detection become unreliable and the assembly degrades or fails, which is
  what the comparison is meant to show.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

MIN_POINTS = 4


def _check_points(points: Any) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"expected an (N, 3) point array, got shape {pts.shape}")
    return pts[np.isfinite(pts).all(axis=1)]


def _ground(pts: np.ndarray, ground_z: float | None) -> float:
    return float(pts[:, 2].min()) if ground_z is None else float(ground_z)


def outline(points: np.ndarray, footprint: Any = None, hull: str = "convex", concave_ratio: float = 0.3):
    """The 2D outline a baseline builds on: the footprint (shapely polygon or an (K, 2)
    coordinate sequence; made valid, its parts that run along each other within
    ``MULTIPOLYGON_MERGE_M`` merged as the tiling merges them, then the largest part kept) or a
    hull of the points' xy. None when no polygon with area results."""
    import shapely
    from shapely.geometry import MultiPoint, Polygon
    from shapely.geometry.polygon import orient

    if footprint is not None:
        poly = footprint if isinstance(footprint, shapely.Geometry) else Polygon(np.asarray(footprint)[:, :2])
        poly = shapely.make_valid(poly)
    else:
        mp = MultiPoint(np.asarray(points)[:, :2])
        if hull == "convex":
            poly = mp.convex_hull
        elif hull == "concave":
            poly = shapely.concave_hull(mp, ratio=concave_ratio)
        else:
            raise ValueError(f"hull must be 'convex' or 'concave', got {hull!r}")
    polys = [g for g in getattr(poly, "geoms", [poly]) if g.geom_type == "Polygon" and g.area > 0]
    if not polys:
        return None
    if footprint is not None and len(polys) > 1:
        # a footprint of pieces a centimetre apart (reference ground surfaces often are) is one
        # building: the same outline ``arcpro run`` gets (tiling.footprints.merge_close_parts)
        from arcpro_geo.tiling.footprints import MULTIPOLYGON_MERGE_M, merge_close_parts

        polys = [g for g in merge_close_parts(polys, MULTIPOLYGON_MERGE_M) if g.geom_type == "Polygon" and g.area > 0]
    return orient(max(polys, key=lambda g: g.area), 1.0)  # counter-clockwise exterior


def _extrude(poly, z0: float, z1: float):
    import trimesh

    if not z1 > z0:
        return None
    mesh = trimesh.creation.extrude_polygon(poly, height=z1 - z0)
    mesh.apply_translation([0.0, 0.0, z0])
    return mesh


def obb_baseline(points: Any, footprint: Any = None, ground_z: float | None = None, upright: bool = True):
    """Oriented bounding box of the points (see module docstring)."""
    import trimesh

    pts = _check_points(points)
    if len(pts) < MIN_POINTS:
        return None
    if not upright:
        transform, extents = trimesh.bounds.oriented_bounds(pts)
        if not (np.asarray(extents) > 0).all():
            return None
        return trimesh.creation.box(extents=extents, transform=np.linalg.inv(transform))
    poly = outline(pts, footprint)
    if poly is None:
        return None
    return _extrude(poly.minimum_rotated_rectangle, _ground(pts, ground_z), float(pts[:, 2].max()))


def _percentile_extrusion(pts: np.ndarray, poly, ground_z: float | None, roof_percentile: float):
    import shapely

    if poly is None:
        return None
    z0 = _ground(pts, ground_z)
    inside = shapely.contains_xy(poly.buffer(1e-6), pts[:, 0], pts[:, 1]) & (pts[:, 2] > z0)
    if not inside.any():
        return None
    return _extrude(poly, z0, float(np.percentile(pts[inside, 2], roof_percentile)))


def hull_extrusion_baseline(points: Any, footprint: Any = None, ground_z: float | None = None,
                            roof_percentile: float = 90.0, hull: str = "convex"):
    """The points' 2D hull extruded to the ``roof_percentile`` of their heights. ``footprint`` is
    accepted for the common signature and not used: a footprint makes it ``footprint-lod1``."""
    pts = _check_points(points)
    if len(pts) < MIN_POINTS:
        return None
    return _percentile_extrusion(pts, outline(pts, hull=hull), ground_z, roof_percentile)


FOOTPRINT_LOD1_PERCENTILE = 70.0


def footprint_lod1_baseline(points: Any, footprint: Any = None, ground_z: float | None = None,
                            roof_percentile: float = FOOTPRINT_LOD1_PERCENTILE):
    """3dfier-style LOD1: ``footprint`` (shapely polygon or (K, 2) coordinates) extruded from the
    ground to the ``roof_percentile`` of the heights of the points inside it."""
    if footprint is None:
        raise ValueError("footprint-lod1 needs the building's footprint polygon")
    pts = _check_points(points)
    if len(pts) < MIN_POINTS:
        return None
    return _percentile_extrusion(pts, outline(pts, footprint), ground_z, roof_percentile)


def _ransac_plane(pts: np.ndarray, distance_m: float, iterations: int, rng: np.random.Generator):
    """The plane through 3 sampled points with the most points within ``distance_m``
    (seeded numpy RANSAC: open3d's multi-threaded ``segment_plane`` does not repeat exactly)."""
    n_pts = len(pts)
    best_n, best_d, best_inl = None, 0.0, np.empty(0, dtype=np.int64)
    for start in range(0, iterations, 256):
        k = min(256, iterations - start)
        tri = np.stack([rng.choice(n_pts, 3, replace=False) for _ in range(k)])
        a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
        nrm = np.cross(b - a, c - a)
        length = np.linalg.norm(nrm, axis=1)
        ok = length > 1e-12
        if not ok.any():
            continue
        nrm = nrm[ok] / length[ok, None]
        d = -np.einsum("ij,ij->i", nrm, a[ok])
        dist = np.abs(pts @ nrm.T + d)  # (N, k)
        counts = (dist <= distance_m).sum(axis=0)
        j = int(np.argmax(counts))
        if counts[j] > len(best_inl):
            best_n, best_d = nrm[j], float(d[j])
            best_inl = np.flatnonzero(dist[:, j] <= distance_m)
    return best_n, best_d, best_inl


def detect_planes(pts: np.ndarray, distance_m: float = 1.5, min_support: int = 10, max_planes: int = 20,
                  normal_angle_deg: float = 40.0, knn: int = 10, iterations: int = 1000, seed: int = 0):
    """Iterative RANSAC: list of (unit normal (3,), offset d, inlier indices) with n.x + d = 0.
    An inlier must be within ``distance_m`` of the plane and its estimated normal (open3d, k
    nearest neighbours) within ``normal_angle_deg`` of the plane's; a plane with fewer than
    ``min_support`` such points ends the search. Deterministic for a seed."""
    from arcpro_geo.o3d import open3d

    o3d = open3d()

    pts = np.asarray(pts, dtype=np.float64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=min(knn, len(pts))))
    normals = np.asarray(pcd.normals)
    rng = np.random.default_rng(seed)
    remaining = np.arange(len(pts))
    cos_tol = np.cos(np.radians(normal_angle_deg))
    planes = []
    while len(remaining) >= max(min_support, 3) and len(planes) < max_planes:
        n, d, inl = _ransac_plane(pts[remaining], float(distance_m), int(iterations), rng)
        if n is None or not len(inl):
            break
        cand = remaining[inl]
        agree = np.abs(normals[cand] @ n) >= cos_tol
        support = cand[agree]
        if len(support) < min_support:
            break
        # least-squares refit on the supporting points, then the support of the refit plane
        centre = pts[support].mean(axis=0)
        n = np.linalg.svd(pts[support] - centre, full_matrices=False)[2][-1]
        d = float(-n @ centre)
        near = remaining[np.abs(pts[remaining] @ n + d) <= distance_m]
        refit = near[np.abs(normals[near] @ n) >= cos_tol]
        if len(refit) >= min_support:
            support = refit
        planes.append((n, d, support))
        remaining = np.setdiff1d(remaining, support)
    return planes


def _plane_prism(piece, n: np.ndarray, d: float, z0: float, zmax: float):
    """A prism over ``piece`` from z0 up to the plane (clamped to [z0 + 0.1, zmax])."""
    mesh = _extrude(piece, 0.0, 1.0)
    if mesh is None:
        return None
    v = np.asarray(mesh.vertices).copy()
    top = v[:, 2] > 0.5
    z_plane = -(n[0] * v[:, 0] + n[1] * v[:, 1] + d) / n[2]
    v[:, 2] = np.where(top, np.clip(z_plane, z0 + 0.1, zmax), z0)
    mesh.vertices = v
    return mesh


def _union(meshes: list) -> Any:
    import manifold3d as m3d
    import trimesh

    solids = []
    for m in meshes:
        s = m3d.Manifold(m3d.Mesh64(vert_properties=np.ascontiguousarray(m.vertices, dtype=np.float64),
                                    tri_verts=np.ascontiguousarray(m.faces, dtype=np.uint64)))
        if s.status() == m3d.Error.NoError and not s.is_empty():
            solids.append(s)
    if not solids:
        return None
    u = m3d.Manifold.batch_boolean(solids, m3d.OpType.Add)
    if u.status() != m3d.Error.NoError or u.is_empty():
        return None
    out = u.to_mesh64()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts, dtype=np.int64), process=False)


def ransac_baseline(points: Any, footprint: Any = None, ground_z: float | None = None,
                    distance_m: float = 1.5, min_support: int = 10, normal_angle_deg: float = 40.0,
                    roof_min_nz: float = 0.35, seed: int = 0):
    """Plane detection + 2.5D assembly (see module docstring)."""
    import shapely
    from shapely.geometry import MultiPoint

    pts = _check_points(points)
    if len(pts) < max(MIN_POINTS, min_support):
        return None
    poly = outline(pts, footprint)
    if poly is None:
        return None
    z0, zmax = _ground(pts, ground_z), float(pts[:, 2].max())
    planes = detect_planes(pts, distance_m, min_support, normal_angle_deg=normal_angle_deg, seed=seed)
    roofs = [(n if n[2] > 0 else -n, d if n[2] > 0 else -d, idx) for n, d, idx in planes
             if abs(n[2]) >= roof_min_nz and pts[idx, 2].mean() > z0 + 1.0]
    if not roofs:
        return None
    xy = np.concatenate([pts[idx, :2] for _, _, idx in roofs])
    owner = np.concatenate([np.full(len(idx), k) for k, (_, _, idx) in enumerate(roofs)])
    xy, first = np.unique(np.round(xy, 6), axis=0, return_index=True)
    owner = owner[first]
    if len(xy) < 3:
        regions = {int(owner[0]): poly}
    else:
        cells = shapely.voronoi_polygons(MultiPoint(xy), extend_to=poly, ordered=True).geoms
        regions = {k: shapely.union_all([c for c, o in zip(cells, owner) if o == k]).intersection(poly)
                   for k in np.unique(owner).tolist()}
    prisms = []
    for k, region in regions.items():
        n, d, _ = roofs[k]
        for piece in getattr(region, "geoms", [region]):
            if piece.geom_type == "Polygon" and piece.area > 1e-6:
                prism = _plane_prism(piece, n, d, z0, zmax)
                if prism is not None:
                    prisms.append(prism)
    mesh = _union(prisms) if prisms else None
    if mesh is None or len(mesh.faces) == 0 or not mesh.is_watertight or mesh.volume <= 0:
        return None
    return mesh


#: Name -> baseline, all with the signature ``f(points, footprint=None, ground_z=None)``.
BASELINES: dict[str, Callable[..., Any]] = {
    "obb": obb_baseline,
    "hull-extrusion": hull_extrusion_baseline,
    "footprint-lod1": footprint_lod1_baseline,
    "ransac": ransac_baseline,
}
#: Baselines that need a footprint (they are not run where a dataset has none).
NEEDS_FOOTPRINT = ("footprint-lod1",)
