"""Fit of a model to its own input points: the per-building quality figure 3DBAG publishes.

It needs no reference model, so it is computed for every reconstructed building (and written into
exports as a quality attribute): the RMSE and the 90th percentile of the unsigned distance from
each input point to the model surface. It is one-sided on purpose, like 3DBAG's
``b3_rmse_lod22``: parts of the model without points (walls under sparse airborne capture) are
not penalised; use ``mesh_distances`` against a reference for the two-sided view.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from arcpro_geo.metrics.closest import fast_point_to_surface
from arcpro_geo.metrics.mesh import as_trimesh, point_to_surface


@dataclass(frozen=True)
class PointFit:
    """Point-to-surface statistics in the points' units (metres for our data)."""

    rmse_m: float
    p90_m: float
    mean_m: float
    max_m: float
    n_points: int

    def as_dict(self) -> dict[str, float]:
        return {
            "fit_rmse_m": self.rmse_m,
            "fit_p90_m": self.p90_m,
            "fit_mean_m": self.mean_m,
            "fit_max_m": self.max_m,
            "fit_n_points": float(self.n_points),
        }


def point_fit(points: np.ndarray, mesh: Any, exact: bool = False) -> PointFit:
    """RMSE, 90th percentile, mean and max of the distances from ``points`` (N, 3) to ``mesh``.

    The distances come from :func:`~.closest.fast_point_to_surface` (within about 1e-5 m of the
    exact ones); ``exact=True`` uses trimesh's exact closest points throughout."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"expected an (N, 3) point array with N > 0, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("points contain NaN or infinite coordinates")
    d = None
    if not exact:
        if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
            d = fast_point_to_surface(pts, mesh.vertices, mesh.faces)
        else:
            m = as_trimesh(mesh)
            d = fast_point_to_surface(pts, m.vertices, m.faces)
    if d is None:
        d = point_to_surface(pts, mesh)
    return _fit_of(d)


def _fit_of(d: np.ndarray) -> PointFit:
    return PointFit(
        rmse_m=float(np.sqrt(np.mean(d**2))),
        p90_m=float(np.percentile(d, 90)),
        mean_m=float(d.mean()),
        max_m=float(d.max()),
        n_points=int(len(d)),
    )


def fit_rmse(points: np.ndarray, mesh: Any) -> float:
    """Root-mean-square point-to-surface distance (the 3DBAG ``rmse`` figure)."""
    return point_fit(points, mesh).rmse_m


def prism_fit(contour, h: float, points: np.ndarray) -> PointFit:
    """:func:`point_fit` of ``points`` (N, 3) to the closed prism ``contour x [0, h]`` without
    building its mesh: the distance to the nearest of its walls, bottom and top, in closed form
    (inside the outline between 0 and h the nearest of wall, floor and roof; outside, the distance
    to the outline combined with the height beyond the slab). Equal to the mesh path to rounding."""
    import shapely

    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"expected an (N, 3) point array with N > 0, got shape {pts.shape}")
    poly = shapely.Polygon(np.asarray(contour, dtype=np.float64))
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    d_xy = shapely.distance(poly.exterior, shapely.points(x, y))
    inside = shapely.contains_xy(poly, x, y)
    dz = np.maximum(np.maximum(z - h, -z), 0.0)
    within = inside & (dz == 0)
    d = np.where(within, np.minimum(d_xy, np.minimum(z, h - z)),
                 np.where(inside, dz, np.hypot(d_xy, dz)))
    return _fit_of(d)
