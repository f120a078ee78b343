"""Layout of the demo city: terrain, the jittered street grid, and buildings placed along the streets.

Buildings come from the synthesiser, are rotated to face the street, set back from it and kept a
gap apart inside their block; the hard cases (tile border, building pits, the tiny shed) are picked
here too. Everything draws from the random streams :func:`arcpro_geo.synth.city.make_demo_city`
hands in, in a fixed order, so a seed gives the same town every time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon

from ..dsl import Layer, Program, ProgramError, check_program
from .config import SynthConfig
from .trees import synth_program

if TYPE_CHECKING:
    from .city import CityConfig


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
    """False (the caller tries another) when the placed, rounded world program fails the checks
    or one of its roofs cannot be built (rounding a rotated contour can leave a gable's ridge
    through a vertex in a way the roof construction refuses; the scanner builds the same solids)."""
    from ..compiler.errors import CompileError
    from ..compiler.roofs import roof_shape

    try:
        check_program(bld.program)
        for layer in bld.program.layers:
            if layer.pitched:
                c = np.asarray(layer.contour, dtype=np.float64)
                roof_shape(c - c[0], layer.roof)
    except (ProgramError, CompileError):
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

