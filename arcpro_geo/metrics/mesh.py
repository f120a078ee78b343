"""Mesh-to-mesh metrics of the paper's Table 2: HD, Chamfer, #V, #F, #P and the success rate.

Every function accepts a ``trimesh.Trimesh``, a ``(vertices, faces)`` pair, or any object with a
``to_trimesh()`` method (the compiler's ``BuildingModel``), so predictions, baselines and LOD2
references are measured by the same code.

Distances are computed from dense, seeded surface samples of one mesh to the exact surface of the
other (trimesh proximity, rtree-accelerated), in both directions. Using the exact surface on the
target side removes the sampling floor that sample-to-sample distances have, so identical meshes
give exactly 0 and a shifted cube gives exactly the shift.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

DEFAULT_SAMPLES = 10_000
DEFAULT_SEED = 0
#: Two adjacent triangles whose normals differ by less than this belong to one plane (#P).
DEFAULT_PLANE_ANGLE_DEG = 1.0


def as_trimesh(mesh: Any):
    """Return a ``trimesh.Trimesh`` for any accepted mesh form (no processing, no merging)."""
    import trimesh

    if isinstance(mesh, trimesh.Trimesh):
        return mesh
    if hasattr(mesh, "to_trimesh"):
        return mesh.to_trimesh()
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        v = np.asarray(mesh[0], dtype=np.float64)
        f = np.asarray(mesh[1], dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"expected (V, 3) vertices and (F, 3) faces, got {v.shape} and {f.shape}")
        return trimesh.Trimesh(v, f, process=False)
    raise TypeError(f"cannot interpret {type(mesh).__name__} as a mesh")


def sample_surface(mesh: Any, count: int = DEFAULT_SAMPLES, seed: int = DEFAULT_SEED) -> np.ndarray:
    """``count`` points uniformly distributed by area on the surface, deterministic per ``seed``."""
    return sample_surface_faces(mesh, count, seed)[0]


def sample_surface_faces(mesh: Any, count: int = DEFAULT_SAMPLES, seed: int = DEFAULT_SEED) -> tuple[np.ndarray, np.ndarray]:
    """(points, index of the face each lies on): the samples of :func:`sample_surface`."""
    import trimesh

    m = as_trimesh(mesh)
    if len(m.faces) == 0 or not m.area > 0:
        raise ValueError("mesh has no surface area to sample")
    pts, face = trimesh.sample.sample_surface(m, int(count), seed=int(seed))
    return np.asarray(pts, dtype=np.float64), np.asarray(face, dtype=np.int64)


def point_to_surface(points: np.ndarray, mesh: Any) -> np.ndarray:
    """Unsigned distance of each point to the closest point of the mesh surface (same units)."""
    import trimesh

    m = as_trimesh(mesh)
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 0:
        return np.zeros(0)
    _, dist, _ = trimesh.proximity.closest_point(m, pts)
    return np.asarray(dist, dtype=np.float64)


@dataclass(frozen=True)
class MeshDistances:
    """Two-sided distances between a candidate mesh A and a reference mesh B.

    ``*_m`` are in the meshes' units (metres for our data). The ``*_unit`` fields divide by
    ``scale_m``: the edge length of the cube that normalised the input points into
    ``[-0.5, 0.5]^3`` (``Normalization.scale``), the paper's convention; squared quantities are
    divided by ``scale_m**2``. ``hd_sq_unit`` is the paper-comparable HD (see docs/metrics.md).
    Chamfer-L1 is the mean of the two directions' mean distances; Chamfer-L2 the mean of the two
    directions' mean squared distances.
    """

    hd_m: float  # symmetric Hausdorff: max over both directions
    hd_a_to_b_m: float
    hd_b_to_a_m: float
    chamfer_l1_m: float
    chamfer_l2_m2: float
    scale_m: float
    samples: int

    @property
    def hd_unit(self) -> float:
        return self.hd_m / self.scale_m

    @property
    def hd_sq_unit(self) -> float:
        return (self.hd_m / self.scale_m) ** 2

    @property
    def chamfer_l1_unit(self) -> float:
        return self.chamfer_l1_m / self.scale_m

    @property
    def chamfer_l2_unit(self) -> float:
        return self.chamfer_l2_m2 / self.scale_m**2

    def as_dict(self) -> dict[str, float]:
        return {
            "hd_m": self.hd_m,
            "hd_unit": self.hd_unit,
            "hd_sq_unit": self.hd_sq_unit,
            "chamfer_l1_m": self.chamfer_l1_m,
            "chamfer_l1_unit": self.chamfer_l1_unit,
            "chamfer_l2_m2": self.chamfer_l2_m2,
            "chamfer_l2_unit": self.chamfer_l2_unit,
            "scale_m": self.scale_m,
            "samples": float(self.samples),
        }


def _two_sided(da: np.ndarray, db: np.ndarray, scale: float, samples: int) -> MeshDistances:
    """The distances from the two directions' per-sample distances."""
    return MeshDistances(
        hd_m=float(max(da.max(), db.max())),
        hd_a_to_b_m=float(da.max()),
        hd_b_to_a_m=float(db.max()),
        chamfer_l1_m=float((da.mean() + db.mean()) / 2),
        chamfer_l2_m2=float(((da**2).mean() + (db**2).mean()) / 2),
        scale_m=float(scale),
        samples=int(samples),
    )


#: A face whose unit normal has a vertical component below this is a wall (about 6 degrees off vertical).
WALL_NORMAL_Z = 0.1
#: A wall that faces a neighbouring footprint this close (m, across the wall) is a party wall.
PARTY_WALL_M = 0.3


def party_wall_mask(points: np.ndarray, normals: np.ndarray, neighbours, tol_m: float = PARTY_WALL_M) -> np.ndarray:
    """(N,) bool: the samples that lie on a wall (``|normal z| < WALL_NORMAL_Z``) facing
    ``neighbours`` (a shapely geometry: the footprints of the buildings around, in the points'
    frame; or None) within ``tol_m``: the segment across the wall, ``tol_m`` to either side of the
    sample along its normal, touches them. A party wall, the wall a building shares with the one
    beside it; the facade beside it, at right angles, is not one."""
    import shapely

    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    wall = np.abs(nrm[:, 2]) < WALL_NORMAL_Z
    out = np.zeros(len(pts), dtype=bool)
    if neighbours is None or neighbours.is_empty or not wall.any():
        return out
    p, n = pts[wall, :2], nrm[wall, :2]
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    across = shapely.linestrings(np.stack([p - tol_m * n, p + tol_m * n], axis=1))
    shapely.prepare(neighbours)
    out[wall] = shapely.intersects(neighbours, across)
    return out


def mesh_distances(
    a: Any,
    b: Any,
    scale: float = 1.0,
    samples: int = DEFAULT_SAMPLES,
    seed: int = DEFAULT_SEED,
    neighbours=None,
) -> MeshDistances:
    """HD and Chamfer between meshes ``a`` and ``b``: ``samples`` points on each surface
    (seeds ``seed`` and ``seed + 1``) measured against the other's exact surface.

    With ``neighbours`` (the footprints of the buildings around, a shapely geometry in the meshes'
    frame), the samples on party walls (:func:`party_wall_mask`) are left out of both directions;
    the distances are still to the other mesh's whole surface. A reference that models a terrace
    as surfaces without the walls its houses share (a wall there is metres from any surface of it,
    however right) is then compared on what it has. Where every sample of a mesh is on a party
    wall, all of them count."""
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive finite number, got {scale!r}")
    ma, mb = as_trimesh(a), as_trimesh(b)
    sides = []
    for m, other, s in ((ma, mb, seed), (mb, ma, seed + 1)):
        pts, face = sample_surface_faces(m, samples, s)
        if neighbours is not None:
            drop = party_wall_mask(pts, np.asarray(m.face_normals)[face], neighbours)
            if not drop.all():
                pts = pts[~drop]
        sides.append(point_to_surface(pts, other))
    return _two_sided(*sides, scale, samples)


def hausdorff(a: Any, b: Any, scale: float = 1.0, samples: int = DEFAULT_SAMPLES, seed: int = DEFAULT_SEED) -> float:
    """Symmetric Hausdorff distance divided by ``scale`` (1 = in mesh units)."""
    return mesh_distances(a, b, scale, samples, seed).hd_unit


def chamfer(a: Any, b: Any, scale: float = 1.0, samples: int = DEFAULT_SAMPLES, seed: int = DEFAULT_SEED) -> float:
    """Chamfer-L1 (mean of both directions' mean distances) divided by ``scale``."""
    return mesh_distances(a, b, scale, samples, seed).chamfer_l1_unit


def count_vertices(mesh: Any, merge_tol: float = 1e-8) -> int:
    """#V: distinct vertex positions used by faces (duplicates within ``merge_tol`` count once)."""
    m = as_trimesh(mesh)
    if len(m.faces) == 0:
        return 0
    used = np.asarray(m.vertices)[np.unique(np.asarray(m.faces))]
    keys = np.round(used / merge_tol).astype(np.int64) if merge_tol > 0 else used
    return int(len(np.unique(keys, axis=0)))


def count_faces(mesh: Any) -> int:
    """#F: number of triangles."""
    return int(len(as_trimesh(mesh).faces))


def _merged_faces(m) -> np.ndarray:
    """Faces re-indexed so that coincident vertices share an index (adjacency needs it)."""
    v = np.asarray(m.vertices)
    scale = max(float(np.ptp(v, axis=0).max()) if len(v) else 1.0, 1e-12)
    keys = np.round(v / (scale * 1e-9)).astype(np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    return inverse.reshape(-1)[np.asarray(m.faces)]


def plane_labels(mesh: Any, angle_deg: float = DEFAULT_PLANE_ANGLE_DEG) -> np.ndarray:
    """Per-triangle plane id: connected clusters of edge-adjacent triangles whose normals differ
    by less than ``angle_deg``. Zero-area triangles have no normal: they join no cluster (a sliver
    between a wall and a roof must not merge the two) and get -1. Returns (F,) int64."""
    import trimesh
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = as_trimesh(mesh)
    nf = len(m.faces)
    if nf == 0:
        return np.zeros(0, dtype=np.int64)
    faces = _merged_faces(m)
    tri = np.asarray(m.vertices)[np.asarray(m.faces)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    degenerate = norm <= 1e-12 * max(norm.max(), 1e-300)
    normals = cross / np.where(degenerate, 1.0, norm)[:, None]
    tm = trimesh.Trimesh(np.asarray(m.vertices), faces, process=False)
    adj = np.asarray(tm.face_adjacency).reshape(-1, 2)
    if len(adj):
        cosang = np.einsum("ij,ij->i", normals[adj[:, 0]], normals[adj[:, 1]])
        join = (cosang >= np.cos(np.radians(angle_deg))) & ~degenerate[adj[:, 0]] & ~degenerate[adj[:, 1]]
        adj = adj[join]
    g = coo_matrix((np.ones(len(adj)), (adj[:, 0], adj[:, 1])), shape=(nf, nf))
    _, labels = connected_components(g, directed=False)
    labels = labels.astype(np.int64)
    labels[degenerate] = -1
    _, relabel = np.unique(labels[labels >= 0], return_inverse=True)
    out = np.full(nf, -1, dtype=np.int64)
    out[labels >= 0] = relabel
    return out


def count_planes(mesh: Any, angle_deg: float = DEFAULT_PLANE_ANGLE_DEG) -> int:
    """#P: number of clusters of edge-adjacent, coplanar triangles (see ``plane_labels``)."""
    labels = plane_labels(mesh, angle_deg)
    return int(labels.max() + 1) if len(labels) and labels.max() >= 0 else 0


@dataclass(frozen=True)
class MeshCounts:
    n_vertices: int
    n_faces: int
    n_planes: int


def mesh_counts(mesh: Any, angle_deg: float = DEFAULT_PLANE_ANGLE_DEG) -> MeshCounts:
    """#V, #F and #P of one mesh."""
    return MeshCounts(count_vertices(mesh), count_faces(mesh), count_planes(mesh, angle_deg))


def success_rate(results: Iterable[Any]) -> float:
    """R_s: the fraction of results that are not None (a failed reconstruction is None).
    An empty sequence has no defined rate and raises."""
    items: Sequence[Any] = list(results)
    if not items:
        raise ValueError("success rate of an empty result list is undefined")
    return sum(r is not None for r in items) / len(items)
