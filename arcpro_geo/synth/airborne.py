"""Airborne LiDAR scans of synthetic buildings: first returns of rays from above.

What a real airborne tile gives a footprint is not a uniform sample of the building's surface:
rays come from above at a scan angle of a few degrees, each returns the FIRST surface it meets
(upper levels, roofs and trees hide what is below; walls get points only where the tilt exposes
them), density is whatever the flight gave (0.2 to 30 points per m2), the cadastral footprint is
the outline of the walls while the scanned roof overhangs it, and classification is imperfect.
:func:`scan_building` simulates exactly that, analytically (no mesh, no boolean union):

1. Rays: a jittered grid of spacing ``1 / sqrt(density)`` (scan lines along a random flight
   direction) over the building's box plus a ground margin; every ray shares one direction,
   ``scan_angle`` from the vertical towards a random azimuth.
2. First return of each ray: the highest intersection with any layer's solid (its contour
   extruded from its base to its roof surface ``eave + rise * f(x, y)``, the unit shapes of
   :mod:`arcpro_geo.refine.roof_fit`), with a tree crown (an ellipsoid of 2-6 m over some roofs)
   or with the ground plane. The scanned solids overhang the program's walls by ``overhang``
   (every contour offset outwards, eaves at the same height).
3. Range noise (Gaussian, sigma ``noise_m``) along the ray, classification: building (6), ground
   (2), vegetation (5), with a share ``misclass`` of building/vegetation labels swapped.
4. What the tiling stage hands the model: the building-class points inside the footprint (the
   union of the program's root contours, i.e. the walls, not the overhanging roof).

Everything draws from the one generator passed in, so a seed fixes the result.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import Polygon

from arcpro_geo.dsl.program import Program
from arcpro_geo.dsl.roofgeom import unbounded_shape

from .cadastre import cadastral_footprint
from .config import DEFAULT_CONFIG, SynthConfig
from .sample import Sample
from .trees import synth_program

BUILDING, GROUND, VEGETATION = 6, 2, 5


@dataclass(frozen=True)
class AirborneConfig:
    """Ranges drawn per building (uniform unless said otherwise)."""

    density_ppm2: tuple[float, float] = (0.2, 30.0)  # log-uniform
    scan_angle_deg: tuple[float, float] = (0.0, 20.0)
    noise_m: tuple[float, float] = (0.03, 0.10)
    overhang_m: tuple[float, float] = (0.2, 1.0)
    tree_prob: float = 0.25  # probability of a tree crown touching the building
    misclass: tuple[float, float] = (0.0, 0.03)
    ground_margin_m: float = 0.5  # rays beyond the building's box (ground returns around it)
    max_rays: int = 4096  # denser scans are thinned to this (the model reads at most ~2,000 points)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # TOML gives lists
            v = getattr(self, f.name)
            if isinstance(v, list):
                object.__setattr__(self, f.name, tuple(v))
        lo, hi = self.density_ppm2
        if not 0 < lo <= hi:
            raise ValueError(f"density_ppm2 must be 0 < lo <= hi, got {self.density_ppm2}")
        if not 0 <= self.scan_angle_deg[0] <= self.scan_angle_deg[1] < 45:
            raise ValueError(f"scan_angle_deg must lie in [0, 45), got {self.scan_angle_deg}")


@dataclass(frozen=True)
class Scan:
    points: np.ndarray  # (N, 3) world metres: building-class points inside the footprint
    all_points: np.ndarray  # (M, 3) every first return (building, ground, trees)
    classes: np.ndarray  # (M,) uint8 classification of all_points
    info: dict  # the drawn parameters


def _offset(contour, d: float):
    if d <= 0:
        return np.asarray(contour, dtype=np.float64)
    g = Polygon(contour).buffer(d, join_style="mitre", mitre_limit=3.0)
    g = shapely.geometry.polygon.orient(g, 1.0)
    return np.asarray(g.exterior.coords)[:-1]


class _Solid:
    """One layer as scanned: contour (overhang applied), base, eave, roof shape."""

    def __init__(self, layer, base: float, overhang: float):
        self.contour = _offset(layer.contour, overhang)
        self.base, self.eave = base, base + layer.h
        roof = layer.roof
        self.type = "flat" if roof is None else roof.type
        self.rise = 0.0 if roof is None else float(roof.rise)
        self.edge = 0 if roof is None else int(roof.edge)
        # the roof planes are those of the wall contour, continued over the overhang
        self.roof_contour = np.asarray(layer.contour, dtype=np.float64)
        self.poly = Polygon(self.contour)

    def roof_z(self, xy: np.ndarray) -> np.ndarray:
        if self.type == "flat":
            return np.full(len(xy), self.eave)
        # the roof planes of the wall contour, extended over the overhang (values may exceed the
        # unit range there: the eave outside the walls sits lower, as on real buildings)
        f = unbounded_shape(self.roof_contour, self.type, self.edge, xy)
        return self.eave + self.rise * f


def _inside(poly, xy: np.ndarray) -> np.ndarray:
    return shapely.contains_xy(poly, xy[:, 0], xy[:, 1])


def _first_hits(solids: list[_Solid], start: np.ndarray, t: np.ndarray, ground_z: float):
    """Highest hit z of each ray ``q(z) = start + z * t`` (start: its xy at z = 0), the index of the
    solid it hit (-1: ground) and whether it hit a wall."""
    n = len(start)
    best = np.full(n, ground_z)
    who = np.full(n, -1)
    wall = np.zeros(n, dtype=bool)
    tilted = float(np.hypot(*t)) > 1e-9
    for k, s in enumerate(solids):
        # roof: z = roof(q(z)); a contraction while slope * tan(angle) < 1, so iterate from the eave
        z = s.roof_z(start + (s.eave + s.rise) * t)
        for _ in range(60 if tilted and s.type != "flat" else 0):
            z_new = s.roof_z(start + z[:, None] * t)
            done = np.abs(z_new - z).max() < 1e-10
            z = z_new
            if done:
                break
        q = start + z[:, None] * t
        ok = _inside(s.poly, q) & (z > best)
        best[ok], who[ok], wall[ok] = z[ok], k, False
        if not tilted:
            continue
        # walls: where the ray crosses each edge, between the base and the roof; only rays whose
        # path between the base and the top changes side of the contour can cross a wall there
        top = s.eave + max(s.rise, 0.0)
        band = np.nonzero(_inside(s.poly, start + s.base * t) != _inside(s.poly, start + top * t))[0]
        if not len(band):
            continue
        c = s.contour
        a, d = c, np.roll(c, -1, axis=0) - c
        # start + z t = a + s d  ->  2x2 per (ray, edge): [t, -d] [z, s]^T = a - start
        det = t[0] * (-d[:, 1]) - t[1] * (-d[:, 0])
        good = np.abs(det) > 1e-12
        if not good.any():
            continue
        rhs = a[None, :, :] - start[band][:, None, :]  # (B, E, 2)
        zc = (rhs[..., 0] * (-d[:, 1]) - rhs[..., 1] * (-d[:, 0])) / np.where(good, det, 1.0)
        sc = (t[0] * rhs[..., 1] - t[1] * rhs[..., 0]) / np.where(good, det, 1.0)
        valid = good[None] & (sc >= 0) & (sc <= 1) & (zc >= s.base)
        if not valid.any():
            continue
        zc = np.where(valid, zc, -np.inf)
        ri, ei = np.nonzero(valid)
        qz = start[band][ri] + zc[ri, ei][:, None] * t
        roof_at = s.roof_z(qz) if s.type != "flat" else np.full(len(ri), s.eave)
        keep = zc[ri, ei] <= roof_at
        zc_ok = np.full(zc.shape, -np.inf)
        zc_ok[ri[keep], ei[keep]] = zc[ri[keep], ei[keep]]
        zw = np.full(n, -np.inf)
        zw[band] = zc_ok.max(axis=1)
        ok = zw > best
        best[ok], who[ok], wall[ok] = zw[ok], k, True
    return best, who, wall


def _trees(rng, program: Program, p: float):
    """Zero or one tree crown (centre xyz, radii xyz) touching the building's outline."""
    if rng.random() >= p:
        return None
    roots = shapely.union_all([Polygon(l.contour) for l in program.roots()])
    ring = roots.exterior if roots.geom_type == "Polygon" else max(roots.geoms, key=lambda g: g.area).exterior
    at = ring.interpolate(rng.random(), normalized=True)
    r = rng.uniform(2.0, 5.0)
    top = program.ground_z + program.max_height * rng.uniform(0.6, 1.2)
    return np.array([at.x, at.y, top - r * 0.8]), np.array([r, r, r * rng.uniform(0.7, 1.1)])


def _tree_hits(tree, start: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Highest z where each ray enters the crown ellipsoid (-inf where it misses)."""
    if tree is None:
        return np.full(len(start), -np.inf)
    c, r = tree
    # ray point: (start + z t, z); ellipsoid: sum(((p - c) / r)^2) = 1; quadratic in z
    o = np.column_stack([start, np.zeros(len(start))]) - c
    d = np.array([t[0], t[1], 1.0])
    A = float(((d / r) ** 2).sum())
    B = 2 * ((o / r ** 2) @ d)
    C = ((o / r) ** 2).sum(axis=1) - 1
    disc = B * B - 4 * A * C
    z = np.full(len(start), -np.inf)
    hit = disc >= 0
    z[hit] = (-B[hit] + np.sqrt(disc[hit])) / (2 * A)
    return z


def scan_building(program: Program, rng: np.random.Generator, cfg: AirborneConfig = AirborneConfig()) -> Scan:
    """One simulated airborne scan of ``program`` (world metres); see the module docstring."""
    lo, hi = np.log(cfg.density_ppm2[0]), np.log(cfg.density_ppm2[1])
    density = float(np.exp(rng.uniform(lo, hi)))
    angle = math.radians(rng.uniform(*cfg.scan_angle_deg))
    azimuth = rng.uniform(0, 2 * math.pi)
    flight = rng.uniform(0, math.pi)
    noise = rng.uniform(*cfg.noise_m)
    overhang = rng.uniform(*cfg.overhang_m)
    misclass = rng.uniform(*cfg.misclass)
    # rays travel downwards, tilted towards -azimuth: q(z) = start + z * t with t the xy drift per metre up
    t = math.tan(angle) * np.array([math.cos(azimuth), math.sin(azimuth)])

    base = program.base_z()
    solids = [_Solid(l, base[l.name], overhang) for l in program.layers]
    xy_all = np.vstack([s.contour for s in solids])
    top = program.ground_z + program.max_height + max((s.rise for s in solids), default=0.0)
    lo_xy = xy_all.min(axis=0) - cfg.ground_margin_m - abs(top - program.ground_z) * abs(t)
    hi_xy = xy_all.max(axis=0) + cfg.ground_margin_m + abs(top - program.ground_z) * abs(t)
    box_area = float(np.prod(hi_xy - lo_xy))
    spacing = 1.0 / math.sqrt(min(density, cfg.max_rays / max(box_area, 1e-9)))
    # a grid along the flight direction, jittered by a third of the spacing
    cx, cy = (lo_xy + hi_xy) / 2
    half = float(np.hypot(*(hi_xy - lo_xy))) / 2
    g = np.arange(-half, half + spacing, spacing)
    gu, gv = np.meshgrid(g, g)
    uv = np.column_stack([gu.ravel(), gv.ravel()]) + rng.uniform(-spacing / 3, spacing / 3, (gu.size, 2))
    cf, sf = math.cos(flight), math.sin(flight)
    xy = uv @ np.array([[cf, sf], [-sf, cf]]) + (cx, cy)
    xy = xy[(xy >= lo_xy).all(axis=1) & (xy <= hi_xy).all(axis=1)]
    start = xy - program.ground_z * t  # the ray's xy at z = 0

    z, who, wall = _first_hits(solids, start, t, program.ground_z)
    tree = _trees(rng, program, cfg.tree_prob)
    zt = _tree_hits(tree, start, t)
    in_tree = zt > z
    z = np.where(in_tree, zt, z)
    cls = np.where(who >= 0, BUILDING, GROUND).astype(np.uint8)
    cls[in_tree] = VEGETATION
    pts = np.column_stack([start + z[:, None] * t, z])
    # range noise along the ray
    d = np.array([t[0], t[1], 1.0]) / math.sqrt(1 + t @ t)
    pts += rng.normal(0, noise, (len(pts), 1)) * d
    swap = rng.random(len(cls)) < misclass
    cls[swap & (cls == BUILDING)] = VEGETATION
    cls[swap & in_tree] = BUILDING
    footprint = shapely.union_all([Polygon(l.contour) for l in program.roots()])
    keep = (cls == BUILDING) & shapely.contains_xy(footprint, pts[:, 0], pts[:, 1])
    info = {"density_ppm2": density, "spacing_m": spacing, "scan_angle_deg": math.degrees(angle), "noise_m": noise,
            "overhang_m": overhang, "tree": tree is not None, "misclass": misclass,
            "wall_share": float((keep & wall & ~in_tree).sum() / max(keep.sum(), 1))}
    return Scan(pts[keep], pts, cls, info)


def _tuples(d: dict) -> dict:
    return {k: tuple(tuple(x) if isinstance(x, list) else x for x in v) if isinstance(v, list) else v
            for k, v in d.items()}


@dataclass(frozen=True)
class AirborneSampleConfig:
    """Training samples of the GIS setting: ``program`` (SynthConfig fields: the programs),
    ``scan`` (AirborneConfig fields: the simulated flight), and the fewest points a sample may have
    (fewer is a building the run would skip: that scan is drawn again)."""

    program: SynthConfig = DEFAULT_CONFIG
    scan: AirborneConfig = field(default_factory=AirborneConfig)
    min_points: int = 10
    max_scans: int = 8
    paper_share: float = 0.0  # share of samples whose points come from the paper's augmentation instead

    def __post_init__(self) -> None:
        if isinstance(self.program, dict):
            object.__setattr__(self, "program", SynthConfig(**_tuples(self.program)))
        if isinstance(self.scan, dict):
            object.__setattr__(self, "scan", AirborneConfig(**self.scan))
        if self.min_points < 1 or self.max_scans < 1:
            raise ValueError("min_points and max_scans must be >= 1")
        if not 0.0 <= self.paper_share <= 1.0:
            raise ValueError(f"paper_share must be in [0, 1], got {self.paper_share}")


GENERATOR_CONFIG = AirborneSampleConfig  # what arcpro_geo.model.data builds from [train.synth]


def make_airborne_sample(seed: int, cfg: AirborneSampleConfig = AirborneSampleConfig()) -> Sample:
    """The GIS-setting sample of ``seed``: a synthetic program, its simulated airborne scan (the
    building points inside its cadastral footprint) and that footprint; with probability
    ``paper_share`` the points are the paper's augmentation instead (so one model also serves
    the points-only protocol)."""
    rng = np.random.default_rng(seed)
    program, mode = synth_program(rng, cfg.program)
    footprint = cadastral_footprint(program, rng)
    if cfg.paper_share > 0 and rng.random() < cfg.paper_share:
        from .sampling import sample_points

        return Sample(program, sample_points(program, rng, cfg.program), mode, int(seed), footprint)
    scan = None
    for _ in range(cfg.max_scans):
        scan = scan_building(program, rng, cfg.scan)
        if len(scan.points) >= cfg.min_points:
            break
    pts = scan.points
    if len(pts) < cfg.min_points:  # a tiny building under a sparse flight: fall back to a denser one
        dense = dataclasses.replace(cfg.scan, density_ppm2=(cfg.scan.density_ppm2[1],) * 2)
        pts = scan_building(program, rng, dense).points
    return Sample(program, pts.astype(np.float32), mode, int(seed), footprint)
