"""The built-in demo city: a small synthetic town written as real GIS files, with known answers.

``make_demo_city(out_dir)`` lays out a jittered street grid (with one oblique avenue when the town
is at least two blocks wide), places buildings from the synthesiser along the streets inside the
blocks (rotated to face the street, set back from it, never overlapping, with a gap), puts them on
a smooth NAP-like terrain (0-6 m) in EPSG:28992 near Delft, and scans the town like an airborne
LiDAR survey (flight strips along x with a forward- and a backward-looking channel):

- roofs get the nominal density (``roof_density_m2``); a wall gets ``rho * max(0, n.r) / r_z`` per
  channel, i.e. only walls that face the sensor, sparsely (tan of the scan angle); only the outer
  surface is sampled (layer prisms minus what lies inside another prism: the surface the compiler
  makes, checked against it in the tests, without paying for a boolean union per building), so a
  roof under a higher layer gets no points;
- ground (class 2) everywhere outside buildings, street and yard trees (class 5, multiple
  returns), parked cars (class 1), a few high and low outliers (class 7), building points class 6,
  a few cm of noise; points are stored in acquisition order (GPS time) as real files are.

Hard cases, so the batch job meets what real registers and scans hold (listed in ``city.json``):

- ``no_points``: 1-2 buildings whose construction started after the survey: the footprint is in
  the register (status "under construction"), but the scan saw a water-filled building pit, which
  gives no returns at all. ``truth.jsonl`` holds the planned building.
- ``tiny_shed``: a 2-3 m garden shed in a backyard under a tree, which got only a few points.
- ``tile_border``: a building that the boundary between the two LAZ tiles cuts in two.

Files written to ``out_dir``: ``points_1.laz`` and ``points_2.laz`` (LAS 1.4, point format 6,
mm scales, a WKT CRS record; one file with ``tiles=1``), ``footprints.gpkg`` (layer
``footprints``: ``id``, ``status``, ``year_built``, ``area_m2``), ``truth.jsonl`` (one line per
footprint: ``id``, ``case``, ``mode``, ``program`` in the core's JSON form, world coordinates) and
``city.json`` (the manifest). Everything is deterministic per seed; the LAZ files are
byte-identical for the same seed, options and synthesiser version. Every truth program passes
``check_program``; the building count includes the hard cases.
"""
from __future__ import annotations

import datetime
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.strtree import STRtree

from ..dsl import Layer, Program, ProgramError, check_program, program_from_json, program_to_json
from .config import SynthConfig
from .trees import synth_program

CRS = "EPSG:28992"
GROUND_CLASS, BUILDING_CLASS, UNCLASSIFIED_CLASS, VEGETATION_CLASS, NOISE_CLASS = 2, 6, 1, 5, 7
CASES = ("normal", "no_points", "tiny_shed", "tile_border")
FOOTPRINTS_LAYER = "footprints"
_SURVEY_DATE = datetime.date(2024, 3, 15)  # fixed: the LAS header date must not depend on today
log = logging.getLogger(__name__)
_STREAMS = ("layout", "programs", "cases", "clutter", "scan", "noise")


def _city_synth() -> SynthConfig:
    return SynthConfig(footprint_size_m=(8.0, 40.0), total_height_m=(3.0, 20.0), max_layers=8)


@dataclass(frozen=True)
class CityConfig:
    """Layout and survey parameters (metres, points per m², degrees)."""

    origin_xy_m: tuple[float, float] = (85000.0, 447000.0)  # south-west corner, RD New
    block_pitch_m: tuple[float, float] = (85.0, 120.0)  # street axis to street axis
    street_width_m: tuple[float, float] = (12.0, 20.0)
    node_jitter_m: float = 5.0  # street crossings moved by up to this much: kinked streets
    avenue_width_m: float = 22.0
    setback_m: tuple[float, float] = (0.5, 4.0)  # footprint to street edge of the block
    gap_m: tuple[float, float] = (1.5, 5.0)  # between neighbouring footprints
    max_depth_frac: float = 0.4  # footprint depth / block's shorter side (leaves a backyard)
    terrain_m: tuple[float, float] = (0.0, 6.0)
    roof_density_m2: float = 12.0
    ground_density_m2: float = 5.0
    flight_height_m: float = 450.0
    strip_spacing_m: float = 320.0
    look_angle_deg: float = 8.0  # forward/backward tilt of the two scanner channels
    z_noise_m: float = 0.04
    xy_noise_m: float = 0.03
    street_trees_per_100m: float = 3.0
    cars_per_100m: float = 2.5
    outlier_fraction: float = 2e-4
    shed_density_fraction: float = 0.12  # the shed is mostly hidden under its tree
    tiles: int = 2
    hard_cases: bool = True
    synth: SynthConfig = field(default_factory=_city_synth)

    def __post_init__(self) -> None:
        if self.tiles not in (1, 2):
            raise ValueError(f"tiles must be 1 or 2, got {self.tiles}")
        for name in ("roof_density_m2", "ground_density_m2", "flight_height_m", "strip_spacing_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.max_depth_frac <= 0.5:
            raise ValueError(f"max_depth_frac must be in (0, 0.5], got {self.max_depth_frac}")


@dataclass(frozen=True)
class DemoCity:
    """What :func:`make_demo_city` wrote (paths are absolute)."""

    out_dir: Path
    laz_paths: tuple[Path, ...]
    footprints_path: Path
    footprints_layer: str
    truth_path: Path
    manifest_path: Path
    crs: str
    seed: int
    n_buildings: int
    n_points: int
    points_by_class: tuple[tuple[int, int], ...]  # (LAS class, count), ascending class
    bounds_xy: tuple[float, float, float, float]  # of the point cloud
    tile_split_x: float | None  # x of the boundary between the two tiles
    hard_cases: tuple[tuple[str, tuple[str, ...]], ...]  # (case, building ids)
    ids: tuple[str, ...]

    def case_ids(self, case: str) -> tuple[str, ...]:
        return dict(self.hard_cases).get(case, ())


@dataclass(frozen=True)
class TruthBuilding:
    id: str
    case: str
    mode: str
    program: Program


@dataclass
class _Building:
    id: str
    program: Program
    mode: str
    footprint: Polygon
    block: int
    case: str = "normal"


# --- terrain ----------------------------------------------------------------------------------------
class _Terrain:
    """z(x, y): three long waves (500-1500 m, so a town sees gentle slopes and a swell), bounded
    in ``terrain_m``."""

    def __init__(self, rng: np.random.Generator, cfg: CityConfig):
        self.lo, self.hi = cfg.terrain_m
        self.ox, self.oy = cfg.origin_xy_m
        ang = rng.uniform(0, 2 * math.pi, 3)
        self.k = [(math.cos(a) * 2 * math.pi / w, math.sin(a) * 2 * math.pi / w)
                  for a, w in zip(ang, rng.uniform(500.0, 1500.0, 3))]
        self.phase = rng.uniform(0, 2 * math.pi, 3)
        self.amp = np.array([0.25, 0.15, 0.1])  # sums to 0.5: f stays in [0, 1]

    def __call__(self, x, y):
        x, y = np.asarray(x, float) - self.ox, np.asarray(y, float) - self.oy
        f = 0.5 + sum(a * np.sin(kx * x + ky * y + p) for a, (kx, ky), p in zip(self.amp, self.k, self.phase))
        return self.lo + (self.hi - self.lo) * f


# --- street grid ------------------------------------------------------------------------------------
class _Grid:
    """Jittered street grid with a fixed number of columns, grown row by row as blocks are needed."""

    def __init__(self, rng: np.random.Generator, cfg: CityConfig, cols: int):
        self.rng, self.cfg, self.cols = rng, cfg, cols
        ox, oy = cfg.origin_xy_m
        self.xs = ox + np.concatenate([[0.0], np.cumsum(rng.uniform(*cfg.block_pitch_m, cols))])
        self.y = oy
        self.rows = [self._nodes(oy)]
        self.avenue = None
        if cols >= 2:
            a = math.radians(rng.uniform(55.0, 70.0))
            p0 = np.array([self.xs[0] + rng.uniform(0.25, 0.5) * (self.xs[-1] - self.xs[0]), oy])
            d = np.array([math.cos(a), math.sin(a)]) * 20000.0
            self.avenue = LineString([p0 - d, p0 + d])

    def _nodes(self, y: float) -> np.ndarray:
        j = self.cfg.node_jitter_m
        n = self.cols + 1
        return np.column_stack([self.xs + self.rng.uniform(-j, j, n), y + self.rng.uniform(-j, j, n)])

    def next_row(self) -> list[Polygon]:
        """The blocks of one more row, street half-widths cut off, the avenue cut out."""
        self.y += self.rng.uniform(*self.cfg.block_pitch_m)
        prev, cur = self.rows[-1], self._nodes(self.y)
        self.rows.append(cur)
        cut = None if self.avenue is None else self.avenue.buffer(self.cfg.avenue_width_m / 2, cap_style="flat")
        out = []
        for i in range(self.cols):
            quad = Polygon([prev[i], prev[i + 1], cur[i + 1], cur[i]])
            block = quad.buffer(-self.rng.uniform(*self.cfg.street_width_m) / 2, join_style="mitre")
            if cut is not None:
                block = block.difference(cut)
            out.extend(p for p in _parts(block) if p.area > 900.0)
        return [shapely.orient_polygons(p) for p in out]

    def segments(self) -> list[LineString]:
        """Street axes (for trees and cars)."""
        segs = []
        for j, row in enumerate(self.rows):
            segs += [LineString([row[i], row[i + 1]]) for i in range(self.cols)]
            if j:
                segs += [LineString([self.rows[j - 1][i], row[i]]) for i in range(self.cols + 1)]
        if self.avenue is not None:
            box = shapely.box(self.xs[0], self.rows[0][:, 1].min(), self.xs[-1], self.rows[-1][:, 1].max())
            segs += [s for s in _parts(self.avenue.intersection(box), LineString) if s.length > 10]
        return segs


def _parts(geom, kind=Polygon):
    return [g for g in getattr(geom, "geoms", [geom]) if isinstance(g, kind) and not g.is_empty]


# --- buildings ----------------------------------------------------------------------------------------
def _footprint(program: Program) -> Polygon | None:
    """Union of the root contours; None unless it is one valid polygon without holes."""
    u = shapely.union_all([Polygon(l.contour) for l in program.roots()])
    if not isinstance(u, Polygon) or not u.is_valid or u.interiors:
        return None
    return shapely.orient_polygons(Polygon(u.exterior))


def _world_program(program: Program, fn, ground_z: float) -> Program:
    """Map every contour with ``fn`` (rotation + translation), round to 0.1 mm, set the ground."""
    def rounded(x, y):
        u, v = fn(x, y)
        return round(float(u), 4), round(float(v), 4)

    mapped = program.map_xy(rounded)
    return Program(round(float(ground_z), 3), mapped.layers)


def _valid(bld: _Building) -> bool:
    """False (the caller tries another) when the placed, rounded world program fails the checks."""
    try:
        check_program(bld.program)
    except ProgramError:
        return False
    return True


class _Pool:
    """A few synthesised programs waiting for a plot. A program that fits no plot now may fit the
    next one, so it is kept (up to ``max_tries`` plots) instead of synthesising anew every time."""

    def __init__(self, rng, synth: SynthConfig, size: int = 6, max_tries: int = 25):
        self.rng, self.synth, self.size, self.max_tries = rng, synth, size, max_tries
        self.items: list[list] = []  # [program, mode, local footprint, tries]

    def candidates(self):
        while len(self.items) < self.size:
            program, mode = synth_program(self.rng, self.synth)
            fp = _footprint(program)
            if fp is not None:
                self.items.append([program, mode, fp, 0])
        return list(self.items)

    def take(self, item) -> None:
        self.items.remove(item)

    def age(self) -> None:
        for item in self.items:
            item[3] += 1
        self.items = [it for it in self.items if it[3] < self.max_tries]


def _fit(fp: Polygon, a, d, nrm, s: float, room_u: float, room_v: float, setback: float, along: bool):
    """Rotate a footprint so its long (or short) axis runs along the street direction ``d``, shrink
    it (xy only) to fit the room left on the edge, and place it at ``s`` along the edge starting at
    ``a``, ``setback`` inward. Returns the xy map and the length used along the edge, or None."""
    rect = np.asarray(fp.minimum_rotated_rectangle.exterior.coords)[:3]
    e1, e2 = rect[1] - rect[0], rect[2] - rect[1]
    axis = e1 if (np.linalg.norm(e1) >= np.linalg.norm(e2)) == along else e2
    rot = math.atan2(d[1], d[0]) - math.atan2(axis[1], axis[0])
    c, sn = math.cos(rot), math.sin(rot)
    pts = np.asarray(fp.exterior.coords) @ np.array([[c, sn], [-sn, c]])
    u, v = pts @ d, pts @ nrm
    w, dep = float(np.ptp(u)), float(np.ptp(v))
    k = min(1.0, room_u / w, room_v / dep)
    if k * max(w, dep) < 8.0:
        return None
    t = a + d * (s - k * u.min()) + nrm * (setback - k * v.min())

    def fn(x, y):
        return t[0] + k * (c * x - sn * y), t[1] + k * (sn * x + c * y)

    return fn, k * w


def _try_plot(item, block, placed, a, d, nrm, s, length, room_v, rng, cfg, terrain, bid, bi):
    """The building made from a pool ``item`` at this plot, or None when it does not fit."""
    program, mode, fp, _ = item
    setback, gap = rng.uniform(*cfg.setback_m), rng.uniform(*cfg.gap_m)
    made = _fit(fp, a, d, nrm, s, length - s, room_v - setback, setback, rng.random() < 0.7)
    if made is None:
        return None
    fn, used = made
    wfp = shapely.transform(fp, lambda p: np.column_stack(fn(p[:, 0], p[:, 1])))
    if not block.contains(wfp) or any(wfp.distance(o.footprint) < gap for o in placed):
        return None
    c = wfp.centroid
    wp = _world_program(program, fn, terrain(c.x, c.y))
    bld = _Building(bid, wp, mode, _footprint(wp), bi)
    if bld.footprint is None or not _valid(bld):
        return None
    return bld, used + gap


def _fill_block(block: Polygon, bi: int, start_id: int, want: int, pool: _Pool, rng, cfg: CityConfig, terrain) -> list[_Building]:
    """Buildings along every edge of ``block`` (counter-clockwise ring: the interior is on the left)."""
    ring = np.asarray(block.exterior.coords)
    lo, hi = np.asarray(block.bounds[:2]), np.asarray(block.bounds[2:])
    room_v = cfg.max_depth_frac * float(min(hi - lo))
    placed: list[_Building] = []
    for a, b in zip(ring[:-1], ring[1:]):
        length = float(np.linalg.norm(b - a))
        d = (b - a) / max(length, 1e-9)
        nrm = np.array([-d[1], d[0]])
        s = rng.uniform(0.0, 3.0)
        while s < length - 8.0 and len(placed) < want:
            made = None
            for item in pool.candidates():
                made = _try_plot(item, block, placed, a, d, nrm, s, length, room_v, rng, cfg, terrain,
                                 f"demo-{start_id + len(placed):04d}", bi)
                if made is not None:
                    pool.take(item)
                    break
            pool.age()
            if made is None:  # nothing fits here: move on along the street
                s += 6.0
                continue
            placed.append(made[0])
            s += made[1]
    return placed


def _shed(blocks, buildings, next_id: int, rngs, cfg, terrain) -> _Building | None:
    """A 2-3 m garden shed in the backyard of a built-up block, clear of every footprint."""
    rng = rngs["cases"]
    for bi in rng.permutation(len(blocks)):
        mine = [b.footprint for b in buildings if b.block == bi]
        if not mine:
            continue
        free = blocks[bi].buffer(-2.0).difference(shapely.union_all(mine).buffer(3.0))
        if free.area < 30.0:
            continue
        x0, y0, x1, y1 = free.bounds
        for _ in range(50):
            p = Point(rng.uniform(x0, x1), rng.uniform(y0, y1))
            if free.contains(p):
                w, dd, ang = rng.uniform(2.0, 3.0), rng.uniform(1.8, 2.5), rng.uniform(0, math.pi)
                c, s = math.cos(ang), math.sin(ang)
                xy = [(p.x + c * u - s * v, p.y + s * u + c * v) for u, v in
                      ((-w / 2, -dd / 2), (w / 2, -dd / 2), (w / 2, dd / 2), (-w / 2, dd / 2))]
                contour = tuple((round(x, 4), round(y, 4)) for x, y in xy)
                prog = Program(round(float(terrain(p.x, p.y)), 3), (Layer("L1", None, round(rng.uniform(2.2, 2.6), 3), contour),))
                bld = _Building(f"demo-{next_id:04d}", prog, "single", _footprint(prog), int(bi), "tiny_shed")
                if _valid(bld):
                    return bld
    return None


def _layout(n: int, rngs, cfg: CityConfig, terrain):
    """Blocks, street axes and the buildings (street buildings first, then the shed)."""
    n_street = n - 1 if cfg.hard_cases else n
    cols = max(1, round(math.sqrt(max(n_street, 1) / 12.0)))
    grid = _Grid(rngs["layout"], cfg, cols)
    pool = _Pool(rngs["programs"], cfg.synth)
    blocks: list[Polygon] = []
    buildings: list[_Building] = []
    while len(buildings) < n_street:
        if len(grid.rows) > 6 * cols + 20:
            raise RuntimeError(f"demo city: could not place {n_street} buildings in {len(blocks)} blocks")
        for block in grid.next_row():
            blocks.append(block)
            buildings += _fill_block(block, len(blocks) - 1, len(buildings) + 1, n_street - len(buildings), pool,
                                     rngs["layout"], cfg, terrain)
    if cfg.hard_cases:
        shed = _shed(blocks, buildings, len(buildings) + 1, rngs, cfg, terrain)
        if shed is None:
            raise RuntimeError("demo city: found no backyard for the tiny shed")
        buildings.append(shed)
    used = {b.block for b in buildings}  # empty blocks at the end of the last row are dropped
    blocks = [blk for i, blk in enumerate(blocks) if i in used]
    area = shapely.union_all(blocks).envelope.buffer(8.0, join_style="mitre")
    segments = [s for g in grid.segments() for s in _parts(g.intersection(area), LineString) if s.length > 5.0]
    return blocks, area, segments, buildings


def _assign_cases(buildings: list[_Building], cfg: CityConfig, rng) -> float | None:
    """Pick the tile-border building and the building pits; returns the tile split x."""
    street = [b for b in buildings if b.case == "normal"]
    split = None
    if cfg.tiles == 2:
        xs = np.array([b.footprint.centroid.x for b in street])
        border = street[int(np.argsort(xs)[len(xs) // 2])]
        split = round(float(border.footprint.centroid.x), 2)
        if cfg.hard_cases:
            border.case = "tile_border"
    if cfg.hard_cases:
        rest = [b for b in street if b.case == "normal"]
        n_pits = 1 if len(buildings) < 40 else 2
        for k in rng.choice(len(rest), size=min(n_pits, len(rest) - 1), replace=False):
            rest[int(k)].case = "no_points"
    return split


# --- clutter: trees and cars -------------------------------------------------------------------
def _trees(segments, blocks, buildings, rng, cfg: CityConfig, shed: _Building | None):
    """(cx, cy, radius, crown bottom, crown top above ground) for street, yard and shed trees."""
    index = STRtree([b.footprint for b in buildings])
    out = []

    def try_add(x, y, r, forced=False):
        if forced or not len(index.query(Point(x, y).buffer(r + 0.5), predicate="intersects")):
            base = rng.uniform(2.5, 4.0)
            out.append((x, y, r, base, base + rng.uniform(3.0, 9.0)))

    for seg in segments:
        for s in np.arange(rng.uniform(0, 10), seg.length, 100.0 / cfg.street_trees_per_100m):
            p, q = seg.interpolate(s), seg.interpolate(min(s + 1.0, seg.length))
            d = np.array([q.x - p.x, q.y - p.y])
            nrm = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
            side = rng.choice([-1.0, 1.0]) * rng.uniform(3.0, 5.0)
            try_add(p.x + side * nrm[0], p.y + side * nrm[1], rng.uniform(1.5, 3.5))
    for block in blocks:
        x0, y0, x1, y1 = block.bounds
        for _ in range(int(rng.integers(0, 4))):
            x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
            if block.contains(Point(x, y)):
                try_add(x, y, rng.uniform(2.0, 4.5))
    if shed is not None:
        c = shed.footprint.centroid
        out.append((c.x + rng.uniform(-1, 1), c.y + rng.uniform(-1, 1), 3.5, 3.2, 9.0))
    return out


def _tree_points(trees, terrain, rng, cfg: CityConfig):
    pts, ret, nret = [], [], []
    for cx, cy, r, zb, zt in trees:
        n = rng.poisson(1.3 * cfg.roof_density_m2 * math.pi * r * r)
        u = rng.normal(size=(n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        first = rng.random(n) < 0.7  # first returns on the crown's outside, the rest inside
        u[first, 2] = np.abs(u[first, 2])
        rad = np.where(first, 1.0, rng.random(n) ** (1 / 3))
        hz = (zt - zb) / 2
        g = float(terrain(cx, cy))
        pts.append(np.column_stack([cx + r * rad * u[:, 0], cy + r * rad * u[:, 1], g + zb + hz + hz * rad * u[:, 2]]))
        nr = rng.integers(2, 4, n)
        ret.append(np.where(first, 1, np.minimum(2, nr)))
        nret.append(nr)
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, int), np.zeros(0, int)
    return np.concatenate(pts), np.concatenate(ret), np.concatenate(nret)


def _car_points(segments, buildings, terrain, rng, cfg: CityConfig) -> np.ndarray:
    """Roofs of parked cars along the street axes (4.4 x 1.8 m at 1.4 m), clear of footprints."""
    index = STRtree([b.footprint for b in buildings])
    out = []
    for seg in segments:
        for s in np.arange(rng.uniform(0, 20), seg.length - 5, 100.0 / cfg.cars_per_100m):
            p, q = seg.interpolate(s), seg.interpolate(s + 1.0)
            d = np.array([q.x - p.x, q.y - p.y])
            d /= max(np.linalg.norm(d), 1e-9)
            nrm = np.array([-d[1], d[0]])
            c = np.array([p.x, p.y]) + nrm * rng.choice([-1.0, 1.0]) * rng.uniform(3.0, 4.5)
            if len(index.query(Point(c).buffer(3.0), predicate="intersects")):
                continue
            n = rng.poisson(cfg.roof_density_m2 * 4.4 * 1.8)
            a, b = rng.uniform(-2.2, 2.2, n), rng.uniform(-0.9, 0.9, n)
            xy = c + a[:, None] * d + b[:, None] * nrm
            out.append(np.column_stack([xy, terrain(xy[:, 0], xy[:, 1]) + 1.4 - 0.1 * (a / 2.2) ** 2]))
    return np.concatenate(out) if out else np.zeros((0, 3))


# --- the scan -------------------------------------------------------------------------------------
def _strip_of(y, y_first: float, cfg: CityConfig):
    k = np.maximum(np.round((np.asarray(y) - y_first) / cfg.strip_spacing_m), 0).astype(np.int64)
    return k, y_first + k * cfg.strip_spacing_m


def _prism_triangles(program: Program):
    """Roof and wall triangles of every layer prism (world metres, outward normals), the layer of
    each and whether it is a roof."""
    import mapbox_earcut

    base, top = program.base_z(), program.top_z()
    tris, layer, roof = [], [], []
    for li, l in enumerate(program.layers):
        c = np.asarray(l.contour, float)
        n = len(c)
        z0, z1 = base[l.name], top[l.name]
        idx = mapbox_earcut.triangulate_float64(c, np.array([n], np.uint32)).astype(np.int64).reshape(-1, 3)
        top_tris = np.concatenate([c[idx], np.full((len(idx), 3, 1), z1)], axis=2)
        a0, b0 = np.column_stack([c, np.full(n, z0)]), np.column_stack([np.roll(c, -1, 0), np.full(n, z0)])
        a1, b1 = a0 + [0, 0, z1 - z0], b0 + [0, 0, z1 - z0]
        tris += [top_tris, np.stack([a0, b0, b1], 1), np.stack([a0, b1, a1], 1)]
        layer.append(np.full(len(top_tris) + 2 * n, li))
        roof.append(np.arange(len(top_tris) + 2 * n) < len(top_tris))
    tris, roof = np.concatenate(tris), np.concatenate(roof)
    flip = roof & (np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])[:, 2] < 0)
    tris[flip] = tris[flip][:, [0, 2, 1]]
    return tris, np.concatenate(layer), roof


def _visible(xyz, layer, roof, program: Program, eps: float = 1e-3) -> np.ndarray:
    """False for points inside another layer's prism: a roof under the layer standing on it, the
    walls shared by touching or overlapping layers. Coplanar roofs of overlapping layers count once
    (the lower layer index keeps them). What is left is the outer surface the compiler would make."""
    keep = np.ones(len(xyz), bool)
    base, top = program.base_z(), program.top_z()
    for j, l in enumerate(program.layers):
        z0, z1, z = base[l.name], top[l.name], xyz[:, 2]
        m = keep & (layer != j) & (((z >= z0 - eps) & (z < z1 - eps)) | (roof & (np.abs(z - z1) < eps) & (layer > j)))
        if m.any():
            i = np.flatnonzero(m)
            keep[i[shapely.contains_xy(Polygon(l.contour).buffer(eps), xyz[i, 0], xyz[i, 1])]] = False
    return keep


def _sample_triangles(tris, density, rng):
    counts = rng.poisson(0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1) * density)
    idx = np.repeat(np.arange(len(tris)), counts)
    r1, r2 = np.sqrt(rng.random(len(idx))), rng.random(len(idx))
    t = tris[idx]
    return (1 - r1)[:, None] * t[:, 0] + (r1 * (1 - r2))[:, None] * t[:, 1] + (r1 * r2)[:, None] * t[:, 2], idx


def _scan_density(tris, y_first: float, cfg: CityConfig) -> np.ndarray:
    """Points per m² of each triangle: ``rho * max(0, n.r) / r_z`` summed over the two channels
    (forward/backward looking, each half the pulses) towards the nearest strip's sensor."""
    cross = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    n = cross / np.maximum(np.linalg.norm(cross, axis=1), 1e-12)[:, None]
    cen = tris.mean(axis=1)
    _, y_line = _strip_of(cen[:, 1], y_first, cfg)
    h = cfg.flight_height_m
    dens = np.zeros(len(tris))
    for tilt in (-1.0, 1.0):
        r = np.column_stack([np.full(len(cen), tilt * h * math.tan(math.radians(cfg.look_angle_deg))),
                             y_line - cen[:, 1], np.full(len(cen), h)])
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        dens += 0.5 * cfg.roof_density_m2 * np.maximum(0.0, np.einsum("ij,ij->i", n, r)) / r[:, 2]
    return dens


def _building_points(b: _Building, y_first: float, rng, cfg: CityConfig):
    """Noise-free points on one building's outer surface and a wall flag per point."""
    tris, layer, roof = _prism_triangles(b.program)
    dens = _scan_density(tris, y_first, cfg) * (cfg.shed_density_fraction if b.case == "tiny_shed" else 1.0)
    xyz, idx = _sample_triangles(tris, dens, rng)
    keep = _visible(xyz, layer[idx], roof[idx], b.program)
    return xyz[keep], ~roof[idx][keep]


def _surface_points(buildings, y_first: float, rng, cfg: CityConfig):
    """Building points (class 6) of every scanned building, and the wall flag."""
    parts = [_building_points(b, y_first, rng, cfg) for b in buildings if b.case != "no_points"]
    return np.concatenate([p for p, _ in parts]), np.concatenate([w for _, w in parts])


@dataclass(frozen=True)
class _Cells:
    """Points generated cell by cell (row-major ``cell_m`` squares), so that ``start[c]:start[c+1]``
    are the points of cell ``c``: footprint tests look only at the cells a footprint touches."""

    x0: float
    y0: float
    nx: int
    ny: int
    cell_m: float
    start: np.ndarray

    def candidates(self, bounds) -> np.ndarray:
        cx0, cy0 = (max(int((v - o) // self.cell_m), 0) for v, o in zip(bounds[:2], (self.x0, self.y0)))
        cx1 = min(int((bounds[2] - self.x0) // self.cell_m), self.nx - 1)
        cy1 = min(int((bounds[3] - self.y0) // self.cell_m), self.ny - 1)
        rows = [np.arange(self.start[cy * self.nx + cx0], self.start[cy * self.nx + cx1 + 1]) for cy in range(cy0, cy1 + 1)]
        return np.concatenate(rows) if rows and cx1 >= cx0 else np.zeros(0, np.int64)


def _ground(x0, y0, x1, y1, density: float, rng, cell_m: float = 10.0):
    """Uniform random ground xy (a Poisson process of ``density`` per m²) and its cells."""
    nx, ny = max(1, math.ceil((x1 - x0) / cell_m)), max(1, math.ceil((y1 - y0) / cell_m))
    counts = rng.poisson(density * cell_m * cell_m, nx * ny)
    cell = np.repeat(np.arange(nx * ny), counts)
    x = x0 + (cell % nx + rng.random(len(cell))) * cell_m
    y = y0 + (cell // nx + rng.random(len(cell))) * cell_m
    inside = (x < x1) & (y < y1)  # cells on the far edges stick out
    cells = _Cells(x0, y0, nx, ny, cell_m, np.concatenate([[0], np.cumsum(counts)]))
    return x, y, inside, cells


def _inside_any(x, y, polygons, cells: _Cells | None = None) -> np.ndarray:
    """Point-in-polygon for many polygons; with ``cells`` each polygon tests only its cells."""
    hit = np.zeros(len(x), bool)
    for poly in polygons:
        bx0, by0, bx1, by1 = poly.bounds
        cand = np.arange(len(x)) if cells is None else cells.candidates(poly.bounds)
        cand = cand[(x[cand] >= bx0) & (x[cand] <= bx1) & (y[cand] >= by0) & (y[cand] <= by1)]
        hit[cand[shapely.contains_xy(poly, x[cand], y[cand])]] = True
    return hit


def _scan(blocks, area, segments, buildings, terrain, rngs, cfg: CityConfig):
    """All points: xyz (float64), class, return number, number of returns, is-wall flag."""
    rng, nrng = rngs["scan"], rngs["noise"]
    x0, y0, x1, y1 = area.bounds
    y_first = y0 + cfg.strip_spacing_m / 2
    bxyz, wall = _surface_points(buildings, y_first, rng, cfg)
    gx, gy, keep, cells = _ground(x0, y0, x1, y1, cfg.ground_density_m2, rng)
    pits = [b.footprint.buffer(0.3) for b in buildings if b.case == "no_points"]  # no returns, noise or not
    keep &= ~_inside_any(gx, gy, [b.footprint for b in buildings if b.case != "no_points"] + pits, cells)
    gxyz = np.column_stack([gx[keep], gy[keep], terrain(gx[keep], gy[keep])])
    shed = next((b for b in buildings if b.case == "tiny_shed"), None)
    txyz, tret, tnret = _tree_points(_trees(segments, blocks, buildings, rngs["clutter"], cfg, shed), terrain, rng, cfg)
    cxyz = _car_points(segments, buildings, terrain, rngs["clutter"], cfg)
    n_out = max(4, int(cfg.outlier_fraction * (len(bxyz) + len(gxyz))))
    ox, oy = nrng.uniform(x0, x1, n_out), nrng.uniform(y0, y1, n_out)
    oz = terrain(ox, oy) + np.where(nrng.random(n_out) < 0.5, nrng.uniform(30, 150, n_out), -nrng.uniform(0.5, 5, n_out))
    parts = [(bxyz, BUILDING_CLASS), (gxyz, GROUND_CLASS), (txyz, VEGETATION_CLASS), (cxyz, UNCLASSIFIED_CLASS),
             (np.column_stack([ox, oy, oz]), NOISE_CLASS)]
    out = parts[-1][0]  # trees and cars keep clear of every footprint by construction; outliers do not
    parts[-1] = (out[~_inside_any(out[:, 0], out[:, 1], pits)], NOISE_CLASS)
    xyz = np.concatenate([p for p, _ in parts])
    cls = np.concatenate([np.full(len(p), c, np.uint8) for p, c in parts])
    ret = np.ones(len(xyz), np.uint8)
    nret = np.ones(len(xyz), np.uint8)
    t0 = len(bxyz) + len(gxyz)
    ret[t0:t0 + len(txyz)], nret[t0:t0 + len(txyz)] = tret, tnret
    is_wall = np.zeros(len(xyz), bool)
    is_wall[:len(bxyz)] = wall
    noise = nrng.standard_normal((len(xyz), 3), dtype=np.float32)
    xyz += noise * np.array([cfg.xy_noise_m, cfg.xy_noise_m, cfg.z_noise_m], np.float32)
    return xyz, cls, ret, nret, is_wall, y_first, nrng


# --- writing ---------------------------------------------------------------------------------------
def _write_laz(path: Path, xyz, cls, ret, nret, extra, offsets) -> None:
    import laspy
    import pyproj

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = offsets
    header.add_crs(pyproj.CRS(CRS))
    header.creation_date = _SURVEY_DATE
    header.generating_software = "arcpro-geo demo city"
    header.system_identifier = "arcpro-geo synthetic ALS"
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.classification = cls
    las.return_number, las.number_of_returns = ret, nret
    for name, values in extra.items():
        setattr(las, name, values)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as f:  # a file object: laspy would pick compression from the suffix
        las.write(f, do_compress=True, laz_backend=laspy.LazBackend.LazrsParallel)
    os.replace(tmp, path)


def _scan_attributes(xyz, cls, is_wall, y_first, rng, cfg: CityConfig) -> dict:
    """GPS time, scan angle, strip id, intensity.

    Time runs strip by strip (alternating flight direction, 60 m/s), scan line by scan line (lines
    ``1/sqrt(density)`` apart) and across each line in a zig-zag, as an oscillating-mirror scanner
    records: sorted by time, consecutive points are neighbours, which is also what LAZ's delta
    coding needs to compress well."""
    k, y_line = _strip_of(xyz[:, 1], y_first, cfg)
    x0, x1 = xyz[:, 0].min(), xyz[:, 0].max()
    along = np.where(k % 2 == 0, xyz[:, 0] - x0, x1 - xyz[:, 0])
    spacing = 1.0 / math.sqrt(cfg.roof_density_m2)
    line = np.floor(along / spacing)
    across = np.clip((xyz[:, 1] - y_line) / cfg.strip_spacing_m + 0.5, 0.0, 1.0)
    across = np.where(line % 2 == 0, across, 1.0 - across)
    gps = 400000.0 + k * 1200.0 + (line + 0.95 * across) * (spacing / 60.0)
    angle = np.degrees(np.arctan2(xyz[:, 1] - y_line, cfg.flight_height_m))
    base = np.zeros(256)
    base[[GROUND_CLASS, BUILDING_CLASS, VEGETATION_CLASS, UNCLASSIFIED_CLASS, NOISE_CLASS]] = [450, 1100, 350, 900, 150]
    inten = base[cls] * np.where(is_wall, 0.5, 1.0) * rng.uniform(0.75, 1.25, len(xyz))
    return {"gps_time": gps, "scan_angle": np.round(angle / 0.006).astype(np.int16),
            "point_source_id": (k + 1).astype(np.uint16), "intensity": np.clip(inten, 0, 65535).astype(np.uint16)}


def _write_footprints(path: Path, buildings, rng) -> None:
    """The register: a GeoPackage layer of footprint polygons (pyogrio's raw writer: no pandas)."""
    import pyogrio.raw

    fields = {
        "id": np.array([b.id for b in buildings], dtype=object),
        "status": np.array(["under construction" if b.case == "no_points" else "in use" for b in buildings], dtype=object),
        "year_built": np.array([2025 if b.case == "no_points" else int(rng.integers(1890, 2021)) for b in buildings], np.int32),
        "area_m2": np.array([round(b.footprint.area, 2) for b in buildings]),
    }
    if path.exists():
        path.unlink()
    pyogrio.raw.write(str(path), shapely.to_wkb(np.array([b.footprint for b in buildings], dtype=object)),
                      list(fields.values()), list(fields), layer=FOOTPRINTS_LAYER, driver="GPKG",
                      geometry_type="Polygon", crs=CRS)


def _write_truth(path: Path, buildings) -> None:
    with open(path, "w", encoding="utf-8") as f:
        for b in buildings:
            f.write(json.dumps({"id": b.id, "case": b.case, "mode": b.mode, "program": program_to_json(b.program)}) + "\n")


def read_truth(path) -> tuple[TruthBuilding, ...]:
    """The true programs of a demo city (``truth.jsonl``), in file order."""
    out = []
    with open(path, encoding="utf-8") as f:
        for i, line in enumerate(f, start=1):
            if line.strip():
                d = json.loads(line)
                try:
                    out.append(TruthBuilding(d["id"], d["case"], d["mode"], program_from_json(d["program"])))
                except (KeyError, ValueError) as e:
                    raise ValueError(f"{path}, line {i}: not a truth record: {e}") from e
    return tuple(out)


# --- the entry point -------------------------------------------------------------------------------
def make_demo_city(out_dir, n_buildings: int = 60, seed: int = 0, *, config: CityConfig | None = None,
                   footprint_bank: tuple[str, ...] = ()) -> DemoCity:
    """Synthesise, scan and write a demo city of ``n_buildings`` footprints into ``out_dir``.

    ``footprint_bank`` (vector files of real outlines, e.g. ``../shared/data/footprints/*.gpkg``)
    makes half the root contours real ones. Raises ValueError for bad arguments.
    """
    cfg = config or CityConfig()
    if footprint_bank:
        cfg = CityConfig(**{**{f.name: getattr(cfg, f.name) for f in fields(cfg)},
                            "synth": cfg.synth.with_(footprint_paths=tuple(map(str, footprint_bank)))})
    if n_buildings < (6 if cfg.hard_cases else 1):
        raise ValueError(f"n_buildings must be >= {6 if cfg.hard_cases else 1} (hard cases need room), got {n_buildings}")
    out = Path(out_dir).absolute()
    out.mkdir(parents=True, exist_ok=True)
    rngs = {name: np.random.default_rng(s) for name, s in zip(_STREAMS, np.random.SeedSequence(seed).spawn(len(_STREAMS)))}
    t0 = time.perf_counter()
    terrain = _Terrain(rngs["layout"], cfg)
    blocks, area, segments, buildings = _layout(n_buildings, rngs, cfg, terrain)
    split = _assign_cases(buildings, cfg, rngs["cases"])
    t1 = time.perf_counter()
    xyz, cls, ret, nret, is_wall, y_first, nrng = _scan(blocks, area, segments, buildings, terrain, rngs, cfg)
    extra = _scan_attributes(xyz, cls, is_wall, y_first, nrng, cfg)
    t2 = time.perf_counter()
    laz_paths = _write_tiles(out, xyz, cls, ret, nret, extra, split, cfg.tiles)
    _write_footprints(out / "footprints.gpkg", buildings, rngs["cases"])
    _write_truth(out / "truth.jsonl", buildings)
    classes, counts = np.unique(cls, return_counts=True)
    bounds = tuple(round(float(v), 3) for v in (*xyz[:, :2].min(axis=0), *xyz[:, :2].max(axis=0)))
    hard = tuple((c, tuple(b.id for b in buildings if b.case == c)) for c in CASES[1:] if any(b.case == c for b in buildings))
    city = DemoCity(out, laz_paths, out / "footprints.gpkg", FOOTPRINTS_LAYER, out / "truth.jsonl",
                    out / "city.json", CRS, int(seed), len(buildings), int(len(xyz)),
                    tuple((int(c), int(n)) for c, n in zip(classes, counts)), bounds, split, hard,
                    tuple(b.id for b in buildings))
    _write_manifest(city, buildings, cfg)
    log.info("demo city: %d buildings, %d points; layout %.2f s, scan %.2f s, write %.2f s",
             len(buildings), len(xyz), t1 - t0, t2 - t1, time.perf_counter() - t2)
    return city


def _write_tiles(out: Path, xyz, cls, ret, nret, extra, split: float | None, tiles: int) -> tuple[Path, ...]:
    """One LAZ per tile (west of ``split``, east of it), points in acquisition order."""
    order = np.argsort(extra["gps_time"], kind="stable")
    offsets = np.array([math.floor(xyz[:, 0].min() / 1000) * 1000, math.floor(xyz[:, 1].min() / 1000) * 1000, 0.0])
    tile_of = np.zeros(len(xyz), int) if split is None else (xyz[order, 0] >= split).astype(int)
    paths = []
    for t in range(tiles):
        sel = order[tile_of == t]
        paths.append(out / f"points_{t + 1}.laz")
        _write_laz(paths[-1], xyz[sel], cls[sel], ret[sel], nret[sel], {k: v[sel] for k, v in extra.items()}, offsets)
    return tuple(paths)


def _write_manifest(city: DemoCity, buildings, cfg: CityConfig) -> None:
    zs = [b.program.ground_z for b in buildings]
    doc = {
        "kind": "arcpro-geo demo city",
        "seed": city.seed,
        "crs": city.crs,
        "n_buildings": city.n_buildings,
        "n_points": city.n_points,
        "points_by_class": {str(c): n for c, n in city.points_by_class},
        "bounds_xy": list(city.bounds_xy),
        "ground_z_range": [min(zs), max(zs)],
        "files": {"points": [p.name for p in city.laz_paths], "footprints": city.footprints_path.name,
                  "footprints_layer": city.footprints_layer, "truth": city.truth_path.name},
        "tile_split_x": city.tile_split_x,
        "hard_cases": {c: list(ids) for c, ids in city.hard_cases},
        "hard_case_notes": {
            "no_points": "construction started after the survey: footprint registered, a water-filled pit, no returns",
            "tiny_shed": "2-3 m garden shed under a tree: only a few points",
            "tile_border": "cut by the boundary between the two LAZ tiles (x = tile_split_x)",
        },
        "modes": {m: sum(b.mode == m for b in buildings) for m in sorted({b.mode for b in buildings})},
        "survey": {k: getattr(cfg, k) for k in ("roof_density_m2", "ground_density_m2", "flight_height_m",
                                                 "strip_spacing_m", "look_angle_deg", "z_noise_m", "xy_noise_m")},
        "classes": {"1": "unclassified (cars)", "2": "ground", "5": "high vegetation", "6": "building", "7": "noise"},
    }
    city.manifest_path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def load_demo_city(out_dir) -> DemoCity:
    """The :class:`DemoCity` of a folder written by :func:`make_demo_city` (from its ``city.json``)."""
    out = Path(out_dir).absolute()
    doc = json.loads((out / "city.json").read_text(encoding="utf-8"))
    files = doc["files"]
    ids = tuple(t.id for t in read_truth(out / files["truth"]))
    return DemoCity(out, tuple(out / p for p in files["points"]), out / files["footprints"], files["footprints_layer"],
                    out / files["truth"], out / "city.json", doc["crs"], int(doc["seed"]), int(doc["n_buildings"]),
                    int(doc["n_points"]), tuple(sorted((int(c), int(n)) for c, n in doc["points_by_class"].items())),
                    tuple(doc["bounds_xy"]), doc["tile_split_x"],
                    tuple((c, tuple(v)) for c, v in doc["hard_cases"].items()), ids)
