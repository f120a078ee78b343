"""Roofs of synthetic buildings, in the proportions of a European city.

Every leaf layer (a layer without children) gets a roof type drawn from one of three tables of
:class:`~arcpro_geo.synth.config.SynthConfig`:

* ``roof_small_weights`` for small residential volumes (footprint at most ``roof_small_area_m2``
  and eaves at most ``roof_small_height_m`` above the ground): mostly gable and hip;
* ``roof_annex_weights`` for the annexes of ``multi_root`` buildings: mostly shed and flat;
* ``roof_large_weights`` for everything else (large or tall blocks): mostly flat.

Layers with children stay flat (podiums, setbacks), except the dormers' parents. Hip and pyramid
need a convex contour; on a non-convex one they become gable. The pitch is uniform in
``roof_pitch_deg``: the rise is ``tan(pitch)`` times the run (half the width across the ridge for a
gable, the depth for a shed, the inscribed radius for a hip, the apex's distance to the nearest
edge for a pyramid), capped so the ridge stays within the upper end of ``total_height_m`` (a roof
that would need less than the lowest pitch becomes flat); the walls keep the storey heights the
tree drew, so the roof comes on top of the sample's wall-height limit as on real houses. The ridge runs along the contour's longest edge
with probability ``roof_ridge_long_prob``, otherwise along the edge most perpendicular to it; a
shed's low eave lies on that edge. With probability ``dormer_prob`` a gable or hip on a small
four-cornered layer gets one to three dormers: boxes flush with a long facade, standing on
the eave plane and poking through the roof, each with a small gable (ridge perpendicular to the
facade) or shed roof.

With ``pitched_roofs=False`` nothing here runs (and no random number is drawn): every roof is
flat, exactly the synthesis before roofs existed.
"""
from __future__ import annotations

import math

import numpy as np
from shapely.geometry import Polygon

from ..dsl.program import Roof
from ..compiler.roofs import inscribed_radius
from ..dsl.roofcheck import is_convex
from .contours import pick

_MIN_DORMER_M = 1.0


def _run(contour: np.ndarray, kind: str, edge: int) -> float:
    """The horizontal distance over which the roof rises (see the module docstring)."""
    n = len(contour)
    if kind in ("gable", "shed"):
        p, q = contour[edge], contour[(edge + 1) % n]
        u = (q - p) / np.linalg.norm(q - p)
        d = (contour - p) @ np.array([-u[1], u[0]])
        depth = float(d.max() - d.min())
        return depth / 2 if kind == "gable" else depth
    if kind == "hip":
        return inscribed_radius(contour)  # the ridge is above the inscribed circle's centre
    centre = np.asarray(Polygon(contour).centroid.coords[0])
    dists = []
    for k in range(n):
        p, q = contour[k], contour[(k + 1) % n]
        u = (q - p) / np.linalg.norm(q - p)
        dists.append(float((centre - p) @ np.array([-u[1], u[0]])))
    return min(dists)


def ridge_edge(contour: np.ndarray, long_side: bool) -> int:
    """The longest edge, or the edge most perpendicular to it."""
    d = np.roll(contour, -1, axis=0) - contour
    length = np.hypot(d[:, 0], d[:, 1])
    k = int(np.argmax(length))
    if long_side:
        return k
    u = d / length[:, None]
    score = np.abs(u @ u[k]) - 1e-3 * length / length.max()  # ties: the longer one
    return int(np.argmin(score))


def draw_roof(rng, cfg, contour: np.ndarray, weights, room: float) -> Roof | None:
    """A roof for ``contour`` (None = flat) with at most ``room`` metres of rise."""
    names = [k for k, _ in weights]
    kind = names[pick(rng, np.array([w for _, w in weights], float))]
    pitch = rng.uniform(*cfg.roof_pitch_deg)
    long_side = rng.random() < cfg.roof_ridge_long_prob
    if kind == "flat":
        return None
    if kind in ("hip", "pyramid") and not is_convex([tuple(p) for p in contour]):
        kind = "gable"
    edge = ridge_edge(contour, long_side) if kind in ("gable", "shed") else 0
    run = _run(contour, kind, edge)
    rise = math.tan(math.radians(pitch)) * run
    if rise > room:
        if math.degrees(math.atan2(room, run)) < cfg.roof_pitch_deg[0]:
            return None
        rise = room
    rise = round(float(rise), 4)
    return Roof(kind, rise, edge) if rise > 0 else None


def dormers(rng, cfg, contour: np.ndarray, roof: Roof, min_feature: float):
    """Dormer contours, heights and roofs on a rectangular ``contour`` under a gable or hip."""
    if len(contour) != 4 or roof.type not in ("gable", "hip"):
        return []
    d = np.roll(contour, -1, axis=0) - contour
    u4 = d / np.hypot(d[:, 0], d[:, 1])[:, None]
    if np.abs(np.einsum("ij,ij->i", u4, np.roll(u4, -1, axis=0))).max() > 0.02:
        return []  # not a rectangle
    d = np.roll(contour, -1, axis=0) - contour
    length = np.hypot(d[:, 0], d[:, 1])
    k = roof.edge if roof.type == "gable" else int(np.argmax(length))
    if roof.type == "hip" and length[k] < length[(k + 1) % 4]:
        k = (k + 1) % 4
    p, L = contour[k], float(length[k])
    u = d[k] / L
    inward = np.array([-u[1], u[0]])
    depth_all = float(length[(k + 1) % 4])
    half = depth_all / 2
    margin = max(0.15 * L if roof.type == "gable" else half + 0.1 * L, min_feature)
    count = int(rng.integers(1, 4))
    width = rng.uniform(1.2, 3.0)
    usable = L - 2 * margin
    if usable < width or width < max(_MIN_DORMER_M, min_feature):
        return []
    count = max(1, min(count, int(usable // (width * 1.6))))
    gap = (usable - count * width) / (count + 1)
    depth = rng.uniform(0.35, 0.6) * half
    if depth < max(_MIN_DORMER_M, 2 * min_feature) or gap < min_feature and count > 1:
        return []
    slope = roof.rise / half
    h = rng.uniform(0.9, 1.15) * slope * depth  # the back of the dormer about meets the roof
    out = []
    kind = "gable" if rng.random() < 0.6 else "shed"
    for i in range(count):
        s = margin + gap + i * (width + gap)
        a = p + s * u
        ring = np.array([a, a + width * u, a + width * u + depth * inward, a + depth * inward])
        if kind == "gable":
            r = Roof("gable", round(float(rng.uniform(0.35, 0.6) * width), 4), 1)  # ridge perpendicular to the facade
        else:
            r = Roof("shed", round(float(rng.uniform(0.1, 0.25) * depth), 4), 0)  # low eave on the facade
        out.append((ring, float(h), r))
    return out
