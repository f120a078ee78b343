"""Evaluation metrics (paper Table 2), baselines and reference datasets.

Mesh metrics: ``mesh_distances`` (HD, Chamfer), ``mesh_counts`` (#V, #F, #P), ``success_rate``;
fit to the input points: ``point_fit``; Light Field Distance: ``arcpro_geo.metrics.lfd``;
baselines: ``arcpro_geo.metrics.baselines``; datasets: ``arcpro_geo.metrics.datasets``.
"""
from arcpro_geo.metrics.baselines import BASELINES, lod1_baseline, obb_baseline, ransac_baseline
from arcpro_geo.metrics.datasets import (
    REFERENCE_DATASETS,
    BuildingCloud,
    ReferenceBuilding,
    ReferenceDataset,
    load_building_clouds,
    load_reference_dataset,
    read_reference_buildings,
    shared_data_root,
)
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
    plane_labels,
    point_to_surface,
    sample_surface,
    success_rate,
)

__all__ = [
    "BASELINES",
    "REFERENCE_DATASETS",
    "BuildingCloud",
    "BuildingScore",
    "score_building",
    "summarise",
    "LightFieldDescriptor",
    "ReferenceBuilding",
    "ReferenceDataset",
    "SparseSampling",
    "descriptor_distance",
    "light_field_descriptor",
    "light_field_distance",
    "load_building_clouds",
    "load_reference_dataset",
    "lod1_baseline",
    "obb_baseline",
    "ransac_baseline",
    "read_reference_buildings",
    "shared_data_root",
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
