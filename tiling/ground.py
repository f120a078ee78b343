"""Ground height per building, and the selection of the building's own points.

With ground classes in the cloud (airborne LiDAR): the median z of the ground-class points in a
ring around the footprint (robust to the odd low outlier and to sloping streets, which average
out around the building). Without them (SfM, unclassified scans): a low percentile of all points
in and around the footprint, whose lowest points are the street and yard. Either way the method
is recorded, and the estimate becomes the model's prior for ``SetGround``.

With a terrain model (``raster.GroundModel``: CSF on an unclassified cloud, or the ground classes
rasterised), the ground is the median terrain height along the ring around the footprint, and
the height rule measures each point against the terrain under it (sloping streets, terraces),
leaving out the points over cells the model calls vegetation.
"""
from __future__ import annotations

import numpy as np

from .assign import AssignedPoints
from .types import (GROUND_CLASS_RING_MEDIAN, INSIDE_PERCENTILE, NO_GROUND, RING_PERCENTILE,
                    GroundEstimate)

#: classes ASPRS reserves for points nobody classified (0 created, 1 unclassified)
UNCLASSIFIED = (0, 1)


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


def estimate_ground_dtm(polygon, model, ring_m: float) -> GroundEstimate:
    """Median terrain height of the model along the footprint's ring (its outline pushed out by
    half the ring width, sampled every cell)."""
    import shapely

    line = shapely.segmentize(polygon.buffer(max(ring_m, model.raster.cell_m) / 2).exterior, model.raster.cell_m)
    xy = shapely.get_coordinates(line)
    z = model.height(xy[:, 0], xy[:, 1])
    return GroundEstimate(float(np.median(z)), f"dtm_{model.method}", int(z.size))


def height_rule(pts: AssignedPoints, ground: GroundEstimate, min_height_m: float, model=None,
                vegetation: bool = True) -> tuple[np.ndarray, str]:
    """Points more than ``min_height_m`` above the ground: above the terrain model under each
    point where there is one (and not over vegetation), else above the building's ground."""
    x, y, z = pts.xyz[:, 0], pts.xyz[:, 1], pts.xyz[:, 2]
    if model is not None:
        keep = z - model.height(x, y) > min_height_m
        rule = f"height>{min_height_m:g}m above the {model.method} terrain model"
        if vegetation and model.vegetation_cue != "none":
            keep &= ~model.is_vegetation(x, y)
            rule += f", vegetation removed by {model.vegetation_cue}"
        elif vegetation:
            rule += ", vegetation kept (no return numbers nor colours to find it by)"
        return keep, rule
    if not np.isfinite(ground.z):
        return np.ones(pts.xyz.shape[0], bool), "all"
    return z > ground.z + min_height_m, f"height>{min_height_m:g}m"


def select_building_points(pts: AssignedPoints, ground: GroundEstimate, classes: tuple[int, ...] | None,
                           min_height_m: float, model=None, vegetation: bool = True) -> tuple[np.ndarray, str]:
    """Boolean mask over ``pts.xyz`` and a description of the rule used.

    ``classes`` non-empty and a classified cloud: keep those classes. Otherwise the height rule:
    keep points more than ``min_height_m`` above the ground estimate, which removes the ground,
    cars and low vegetation that an unclassified cloud has inside a (buffered) footprint.
    """
    if classes and pts.classification is not None:
        return np.isin(pts.classification, classes), "classes=" + ",".join(map(str, classes))
    return height_rule(pts, ground, min_height_m, model, vegetation)


#: the unclassified fallback takes a footprint's unclassified points only where they look like a
#: building: standing this high above the ground ...
FALLBACK_MIN_HEIGHT_M = 2.5
#: ... over at least this share of the footprint (1 m cells), so a car or a bush on a lot is not one
FALLBACK_MIN_COVER = 0.25


def unclassified_fallback(pts: AssignedPoints, ground: GroundEstimate, classes: tuple[int, ...],
                          min_height_m: float, area_m2: float, model=None,
                          vegetation: bool = True) -> tuple[np.ndarray, str, bool]:
    """For a footprint without (enough) points of the building classes in a classified cloud: its
    unclassified points (class 0/1) picked by the height rule, the note that says so, and whether
    they look like a building (``FALLBACK_MIN_HEIGHT_M`` above the ground over
    ``FALLBACK_MIN_COVER`` of the footprint)."""
    keep, rule = height_rule(pts, ground, min_height_m, model, vegetation)
    keep &= np.isin(pts.classification, UNCLASSIFIED)
    n_cls = int(np.count_nonzero(np.isin(pts.classification, classes)))
    xyz = pts.xyz[keep]
    if model is not None:
        h = xyz[:, 2] - model.height(xyz[:, 0], xyz[:, 1])
    else:
        h = xyz[:, 2] - (ground.z if np.isfinite(ground.z) else 0.0)
    tall = xyz[h > FALLBACK_MIN_HEIGHT_M]
    cover = len(np.unique(np.floor(tall[:, :2]).astype(np.int64), axis=0)) / max(area_m2, 1.0) if len(tall) else 0.0
    plausible = cover >= FALLBACK_MIN_COVER
    note = (f"{n_cls} point(s) of classes {','.join(map(str, classes))} in the footprint, so its "
            f"{int(np.count_nonzero(keep))} unclassified point(s) were selected by height above ground instead "
            f"({rule})")
    if not plausible:
        note = (f"its {int(np.count_nonzero(keep))} unclassified point(s) above ground cover {100 * cover:.0f} % of "
                f"the footprint more than {FALLBACK_MIN_HEIGHT_M:g} m up: not taken as the building")
    return keep, note, plausible
