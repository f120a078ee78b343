"""Evaluation metrics (paper Table 2), baselines and reference datasets.

Mesh metrics: ``mesh_distances`` (HD, Chamfer), ``mesh_counts`` (#V, #F, #P), ``success_rate``;
fit to the input points: ``point_fit``; Light Field Distance: ``arcpro_geo.metrics.lfd``;
baselines: ``arcpro_geo.metrics.baselines``; datasets: ``arcpro_geo.metrics.datasets``.
"""
from arcpro_geo.metrics.fit import PointFit, fit_rmse, point_fit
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
    plane_labels,
    point_to_surface,
    sample_surface,
    success_rate,
)

__all__ = [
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
    "plane_labels",
    "point_fit",
    "point_to_surface",
    "sample_surface",
    "success_rate",
]
