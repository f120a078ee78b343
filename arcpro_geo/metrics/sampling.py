"""The sparse-sampling protocol: reference LOD2 surfaces -> the sparse airborne-like input points.

The paper samples its evaluation clouds "at an approximate density of one point per 20 m², with
potential noise and incompleteness" (§5.2). Our references are clean CityJSON, so the noise and
the holes are added explicitly. The steps, all driven by one ``numpy`` generator seeded from
``(seed, crc32(building id))`` so each building's cloud is reproducible on its own:

1. Target count ``N = clip(round(A / density_m2), n_min, n_max)`` where ``A`` is the area the
   sensor can see: roofs plus walls (ground surfaces are never captured from the air). The clip
   keeps N inside the [200, 2000] range the model is trained on; for a small house the minimum
   therefore dominates the density.
2. ``M = ceil(N / (1 - hole_fraction))`` points on the surfaces, faces drawn with probability
   proportional to area x kind weight (roof 1, wall ``wall_weight``, ground 0: airborne capture
   favours roofs) x a per-face jitter uniform in [1 - j, 1 + j] (non-uniform density, as in
   training); uniform positions within each triangle.
3. Holes: pick a random remaining point as anchor and drop its ``hole_size`` nearest remaining
   points, until N remain (the paper's incompleteness by anchors).
4. Noise: isotropic Gaussian with standard deviation ``noise_m`` (airborne LiDAR: 5-15 cm).
"""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from arcpro_geo.compiler.types import GROUND, ROOF, WALL


@dataclass(frozen=True)
class SparseSampling:
    """Parameters of the sparse-sampling protocol (defaults: the benchmark's protocol)."""

    density_m2: float = 20.0  # one point per this many m² of roof + wall
    n_min: int = 200
    n_max: int = 2000
    roof_weight: float = 1.0
    wall_weight: float = 0.25
    ground_weight: float = 0.0
    face_jitter: float = 0.5
    hole_fraction: float = 0.2  # share of the sampled points removed as holes
    hole_size_fraction: float = 0.05  # points dropped per anchor, as a share of the sampled points
    noise_m: float = 0.10

    def __post_init__(self):
        if not (self.density_m2 > 0 and 0 < self.n_min <= self.n_max):
            raise ValueError(f"need density_m2 > 0 and 0 < n_min <= n_max, got {self}")
        if not (0 <= self.hole_fraction < 1 and 0 < self.hole_size_fraction <= 1 and 0 <= self.face_jitter < 1):
            raise ValueError(f"hole_fraction in [0, 1), hole_size_fraction in (0, 1], face_jitter in [0, 1): {self}")
        if min(self.roof_weight, self.wall_weight, self.ground_weight, self.noise_m) < 0:
            raise ValueError(f"weights and noise must be >= 0: {self}")

    def target_count(self, visible_area_m2: float) -> int:
        return int(min(max(round(visible_area_m2 / self.density_m2), self.n_min), self.n_max))

    def sample(self, vertices_m: np.ndarray, faces: np.ndarray, face_kind: np.ndarray,
               seed: int = 0, key: str = "") -> np.ndarray:
        """(N, 3) float64 points in the mesh's frame; ``key`` (the building id) decorrelates
        buildings that share a seed."""
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(key.encode())])
        tri = np.asarray(vertices_m, dtype=np.float64)[np.asarray(faces)]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        kind = np.asarray(face_kind)
        kind_w = np.select([kind == ROOF, kind == WALL, kind == GROUND], [self.roof_weight, self.wall_weight, self.ground_weight], 0.0)
        if not (area * kind_w).sum() > 0:  # no labelled roofs/walls: sample every face evenly
            kind_w = np.ones(len(area))
        visible = float((area * (kind_w > 0)).sum())
        n = self.target_count(visible)
        m = int(math.ceil(n / (1.0 - self.hole_fraction)))
        weight = area * kind_w * rng.uniform(1 - self.face_jitter, 1 + self.face_jitter, len(area))
        pts = _sample_triangles(tri, weight / weight.sum(), m, rng)
        pts = _drop_holes(pts, n, max(1, int(round(self.hole_size_fraction * m))), rng)
        return pts + rng.normal(0.0, self.noise_m, pts.shape) if self.noise_m > 0 else pts

    def sample_building(self, building, seed: int = 0) -> np.ndarray:
        """Points for a ``ReferenceBuilding`` (local frame, metres)."""
        return self.sample(building.vertices_m, building.faces, building.face_kind, seed, building.id)


def _sample_triangles(tri: np.ndarray, prob: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    idx = rng.choice(len(tri), size=count, p=prob)
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    a, b, c = 1 - s, s * (1 - r2), s * r2
    t = tri[idx]
    return a[:, None] * t[:, 0] + b[:, None] * t[:, 1] + c[:, None] * t[:, 2]


def _drop_holes(pts: np.ndarray, keep: int, hole_size: int, rng: np.random.Generator) -> np.ndarray:
    """Remove clusters of ``hole_size`` nearest neighbours around random anchors until ``keep``
    points remain (the last hole is cut to size)."""
    alive = np.ones(len(pts), dtype=bool)
    tree = cKDTree(pts)
    while alive.sum() > keep:
        anchor = rng.choice(np.flatnonzero(alive))
        need = min(hole_size, int(alive.sum()) - keep)
        k = min(len(pts), need + int((~alive).sum()))  # enough neighbours to find `need` alive ones
        _, nb = tree.query(pts[anchor], k=k)
        nb = np.atleast_1d(nb)
        nb = nb[alive[nb]][:need]
        alive[nb] = False
    return pts[alive]
