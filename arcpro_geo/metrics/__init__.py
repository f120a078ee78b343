"""Evaluation metrics (paper Table 2): pure functions of meshes and points.

Mesh metrics: ``mesh_distances`` (HD, Chamfer), ``mesh_counts`` (#V, #F, #P), ``success_rate``;
fit to the input points: ``point_fit``; Light Field Distance: ``arcpro_geo.metrics.lfd``; the
sparse-sampling protocol: ``SparseSampling``. Nothing here imports the model, tiling or the CLI:
baselines, reference datasets and benchmark orchestration live in :mod:`arcpro_geo.bench`.
"""
from arcpro_geo.metrics.evaluate import BuildingScore, score_building, summarise
from arcpro_geo.metrics.fit import PointFit, fit_rmse, point_fit
from arcpro_geo.metrics.lfd import (
    LightFieldDescriptor,
    descriptor_distance,
    light_field_descriptor,
    light_field_distance,
)
from arcpro_geo.metrics.sampling import SparseSampling
from arcpro_geo.metrics.mesh import (
    DEFAULT_PLANE_ANGLE_DEG,
    DEFAULT_SAMPLES,
    MeshCounts,
    MeshDistances,
    as_trimesh,
    chamfer,
    count_faces,
    count_planes,
    count_vertices,
    hausdorff,
    mesh_counts,
    mesh_distances,
    party_wall_mask,
    plane_labels,
    point_to_surface,
    sample_surface,
    success_rate,
)

__all__ = [
    "BuildingScore",
    "score_building",
    "summarise",
    "LightFieldDescriptor",
    "SparseSampling",
    "descriptor_distance",
    "light_field_descriptor",
    "light_field_distance",
    "DEFAULT_PLANE_ANGLE_DEG",
    "DEFAULT_SAMPLES",
    "MeshCounts",
    "MeshDistances",
    "PointFit",
    "as_trimesh",
    "chamfer",
    "count_faces",
    "count_planes",
    "count_vertices",
    "fit_rmse",
    "hausdorff",
    "mesh_counts",
    "mesh_distances",
    "party_wall_mask",
    "plane_labels",
    "point_fit",
    "point_to_surface",
    "sample_surface",
    "success_rate",
]
