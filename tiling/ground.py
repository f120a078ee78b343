"""Ground height per building, and the selection of the building's own points.

With ground classes in the cloud (airborne LiDAR): the median z of the ground-class points in a
ring around the footprint (robust to the odd low outlier and to sloping streets, which average
out around the building). Without them (SfM, unclassified scans): a low percentile of all points
in and around the footprint, whose lowest points are the street and yard. Either way the method
is recorded, and the estimate becomes the model's prior for ``SetGround``.
"""
from __future__ import annotations

import numpy as np

from .assign import AssignedPoints
from .types import (GROUND_CLASS_RING_MEDIAN, INSIDE_PERCENTILE, NO_GROUND, RING_PERCENTILE,
                    GroundEstimate)


def estimate_ground(pts: AssignedPoints, ground_classes: tuple[int, ...], percentile: float,
                    min_ground_points: int) -> GroundEstimate:
    if pts.ring_classification is not None and ground_classes:
        g = np.isin(pts.ring_classification, ground_classes)
        n = int(np.count_nonzero(g))
        if n >= max(min_ground_points, 1):
            return GroundEstimate(float(np.median(pts.ring_z[g])), GROUND_CLASS_RING_MEDIAN, n)
    if pts.ring_z.size:
        z = np.concatenate([pts.ring_z, pts.xyz[:, 2]])
        return GroundEstimate(float(np.percentile(z, percentile)), RING_PERCENTILE, int(z.size))
    if pts.xyz.shape[0]:
        return GroundEstimate(float(np.percentile(pts.xyz[:, 2], percentile)), INSIDE_PERCENTILE,
                              int(pts.xyz.shape[0]))
    return GroundEstimate(float("nan"), NO_GROUND, 0)


def select_building_points(pts: AssignedPoints, ground: GroundEstimate, classes: tuple[int, ...] | None,
                           min_height_m: float) -> tuple[np.ndarray, str]:
    """Boolean mask over ``pts.xyz`` and a description of the rule used.

    ``classes`` non-empty and a classified cloud: keep those classes. Otherwise the height rule:
    keep points more than ``min_height_m`` above the ground estimate, which removes the ground,
    cars and low vegetation that an unclassified cloud has inside a (buffered) footprint.
    """
    if classes and pts.classification is not None:
        return np.isin(pts.classification, classes), "classes=" + ",".join(map(str, classes))
    if not np.isfinite(ground.z):
        return np.ones(pts.xyz.shape[0], bool), "all"
    return pts.xyz[:, 2] > ground.z + min_height_m, f"height>{min_height_m:g}m"
