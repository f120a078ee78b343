"""A synthetic airborne-LiDAR-like scene with known buildings, for tests and benchmarks.

Rectangular buildings of known height on a gently sloping ground, scanned from above: roof
points (class 6), sparse wall points (class 6), ground (class 2) and low clutter such as bushes
and cars (class 1). Written as LAZ streamed in blocks (so a 10 M-point file never sits in memory),
with a real CRS record, plus the footprints as a GeoPackage. Deterministic per seed.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

GROUND, BUILDING, CLUTTER = 2, 6, 1


@dataclass(frozen=True)
class SyntheticBuilding:
    id: str
    x0: float
    y0: float
    x1: float
    y1: float
    height_m: float  # roof height above the local ground


@dataclass(frozen=True)
class SyntheticScene:
    origin_xy: tuple[float, float]  # lower-left corner of the scene, CRS units
    size_m: float
    buildings: tuple[SyntheticBuilding, ...]
    crs: str

    def ground_z(self, x, y):
        """The true ground height: 1.5 m plus a 0.5 % slope in x."""
        return 1.5 + 0.005 * (np.asarray(x) - self.origin_xy[0])


def make_scene(n_side: int = 4, spacing_m: float = 30.0, seed: int = 0,
               origin_xy: tuple[float, float] = (85000.0, 447000.0), crs: str = "EPSG:28992") -> SyntheticScene:
    """An ``n_side`` x ``n_side`` block of rectangular buildings on a street grid."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_side):
        for j in range(n_side):
            cx = origin_xy[0] + (i + 0.5) * spacing_m
            cy = origin_xy[1] + (j + 0.5) * spacing_m
            w, d = rng.uniform(0.35, 0.6, 2) * spacing_m
            out.append(SyntheticBuilding(f"b{i:03d}_{j:03d}", cx - w / 2, cy - d / 2, cx + w / 2, cy + d / 2,
                                         float(rng.uniform(4.0, 25.0))))
    return SyntheticScene(origin_xy, n_side * spacing_m, tuple(out), crs)


def scene_points(scene: SyntheticScene, n_points: int, seed: int = 0, block: int = 1_000_000):
    """Yield (x, y, z, classification) blocks totalling ``n_points`` points (uniform in x/y)."""
    rng = np.random.default_rng(seed)
    ox, oy = scene.origin_xy
    b = scene.buildings
    bx0, by0 = np.array([q.x0 for q in b]), np.array([q.y0 for q in b])
    bx1, by1 = np.array([q.x1 for q in b]), np.array([q.y1 for q in b])
    bh = np.array([q.height_m for q in b])
    spacing = scene.size_m / math.isqrt(len(b)) if b else scene.size_m
    n_side = max(math.isqrt(len(b)), 1)
    done = 0
    while done < n_points:
        n = min(block, n_points - done)
        x = rng.uniform(ox, ox + scene.size_m, n)
        y = rng.uniform(oy, oy + scene.size_m, n)
        g = scene.ground_z(x, y)
        z = g + rng.normal(0, 0.03, n)
        cls = np.full(n, GROUND, np.uint8)
        # which building cell a point falls in (buildings are laid out on the same grid)
        ci = np.clip(((x - ox) // spacing).astype(np.int64), 0, n_side - 1)
        cj = np.clip(((y - oy) // spacing).astype(np.int64), 0, n_side - 1)
        k = ci * n_side + cj
        if len(b):
            inside = (x > bx0[k]) & (x < bx1[k]) & (y > by0[k]) & (y < by1[k])
            gk = scene.ground_z((bx0[k] + bx1[k]) / 2, 0)
            z[inside] = (gk + bh[k])[inside] + rng.normal(0, 0.03, int(inside.sum()))
            cls[inside] = BUILDING
            # a few wall points just inside the outline, uniformly up the wall
            wall = inside & (rng.random(n) < 0.05)
            z[wall] = (gk + rng.random(n) * bh[k])[wall]
        clutter = (cls == GROUND) & (rng.random(n) < 0.08)
        z[clutter] += rng.uniform(0.3, 1.8, int(clutter.sum()))
        cls[clutter] = CLUTTER
        yield x, y, z, cls
        done += n


def write_scene_laz(scene: SyntheticScene, path, n_points: int, seed: int = 0, with_crs: bool = True,
                    classified: bool = True, block: int = 1_000_000) -> str:
    """Write the scene's points as LAS 1.4 / format 6 LAZ (or .las), streamed in blocks."""
    import laspy
    import pyproj

    path = os.fspath(path)
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([scene.origin_xy[0], scene.origin_xy[1], 0.0])
    if with_crs:
        header.add_crs(pyproj.CRS.from_user_input(scene.crs))
    with laspy.open(path, mode="w", header=header) as writer:
        for x, y, z, cls in scene_points(scene, n_points, seed, block):
            rec = laspy.ScaleAwarePointRecord.zeros(len(x), header=header)
            rec.x, rec.y, rec.z = x, y, z
            rec.classification = cls if classified else np.zeros_like(cls)
            writer.write_points(rec)
    return path


def write_scene_footprints(scene: SyntheticScene, path, crs: str | None = None) -> str:
    """The buildings' outlines as a GeoPackage (or any pyogrio format by suffix), in ``crs``."""
    import geopandas
    import shapely

    geoms = [shapely.box(b.x0, b.y0, b.x1, b.y1) for b in scene.buildings]
    gdf = geopandas.GeoDataFrame({"id": [b.id for b in scene.buildings],
                                  "height_m": [b.height_m for b in scene.buildings]},
                                 geometry=geoms, crs=scene.crs)
    if crs is not None:
        gdf = gdf.to_crs(crs)
    gdf.to_file(os.fspath(path))
    return os.fspath(path)
