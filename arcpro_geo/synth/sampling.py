"""Point sampling and augmentation (paper §5.1 and the supplement's "multi-view aerial images").

A program's exterior surface is sampled analytically, without compiling a mesh: every layer
contributes its walls (one quad per contour edge) and its roof (its contour, triangulated by
earcut); ground faces are never sampled. A sample on a face is kept only if it is visible from
outside, i.e. nudged a hair along the face's outward normal it does not land inside another prism
(this removes the parts of a roof under its children, walls shared by touching siblings or roots,
and faces inside overlapping roots). Then, in order:

1. non-uniform density: ``oversample * N`` visible points spread over faces in proportion to
   area times a random per-face weight (``face_weight``; all walls also scaled by ``wall_weight``,
   the airborne preset's way of making walls sparse);
2. incompleteness: a share ``incomplete_ratio`` of them is removed in holes around 1-4 random
   anchors (the nearest points of each anchor), then N are kept at random;
3. noise: with probability ``perlin_prob`` a smooth Perlin-like displacement field, otherwise
   independent uniform noise, both of amplitude ``noise_scale`` times the building's extent
   (the unit-cube scale) per axis;
4. optionally ground points around the footprint (its expanded convex hull or bounding box) and
   outliers (tree-like blobs, car-sized boxes, scattered points), each a share of N.

Everything draws from the one generator passed in, so a seed fixes the result.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import mapbox_earcut
import numpy as np
import shapely
from shapely.geometry import Polygon

from ..dsl.program import Program


@dataclass(frozen=True)
class Surfaces:
    """Flat face tables of a program's prisms (world metres)."""

    extent: float  # largest side of the building's 3D bounding box
    # walls: one row per contour edge
    wall_p0: np.ndarray  # (W, 2)
    wall_d: np.ndarray  # (W, 2) edge vector
    wall_n: np.ndarray  # (W, 2) outward unit normal
    wall_z: np.ndarray  # (W, 2) base, top
    wall_layer: np.ndarray  # (W,) layer index
    wall_len: np.ndarray  # (W,) edge length
    wall_start: np.ndarray  # (L + 1,) first wall row of each layer
    # roofs: one row per earcut triangle
    tri: np.ndarray  # (T, 3, 2)
    tri_z: np.ndarray  # (T,)
    tri_layer: np.ndarray  # (T,)
    tri_area: np.ndarray  # (T,)
    tri_start: np.ndarray  # (L + 1,) first triangle row of each layer
    roof_area: np.ndarray  # (L,) per layer
    covered_area: np.ndarray  # (L,) roof area under the layer's children (hidden)
    # prisms for the visibility test
    polys: tuple  # (L,) prepared shapely polygons
    bbox: np.ndarray  # (L, 6) xmin, ymin, zmin, xmax, ymax, zmax
    hiders: tuple  # (L,) indices of prisms whose box touches layer l's box


def surfaces(program: Program) -> Surfaces:
    layers = program.layers
    base = program.base_z()
    wp0, wd, wn, wz, wl = [], [], [], [], []
    tris, tz, tl = [], [], []
    roof_area = np.zeros(len(layers))
    polys, bbox = [], np.zeros((len(layers), 6))
    for k, layer in enumerate(layers):
        xy = np.asarray(layer.contour, dtype=np.float64)
        z0 = base[layer.name]
        z1 = z0 + layer.h
        d = np.concatenate([xy[1:], xy[:1]]) - xy
        length = np.sqrt((d * d).sum(axis=1))
        wp0.append(xy)
        wd.append(d)
        wn.append(np.column_stack([d[:, 1], -d[:, 0]]) / length[:, None])
        wz.append(np.tile([z0, z1], (len(xy), 1)))
        wl.append(np.full(len(xy), k))
        idx = mapbox_earcut.triangulate_float64(xy, np.array([len(xy)], dtype=np.uint32))
        t = xy[np.asarray(idx, dtype=np.int64).reshape(-1, 3)]
        tris.append(t)
        tz.append(np.full(len(t), z1))
        tl.append(np.full(len(t), k))
        poly = Polygon(xy)
        shapely.prepare(poly)
        polys.append(poly)
        bbox[k] = [*xy.min(axis=0), z0, *xy.max(axis=0), z1]
    tri = np.concatenate(tris)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    tri_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    tri_layer = np.concatenate(tl)
    np.add.at(roof_area, tri_layer, tri_area)
    lo, hi = bbox[:, :3].min(axis=0), bbox[:, 3:].max(axis=0)
    extent = float((hi - lo).max())
    eps = 1e-6 * extent
    hiders = []
    for k in range(len(layers)):
        touch = np.all(bbox[:, :3] <= bbox[k, 3:] + eps, axis=1) & np.all(bbox[:, 3:] >= bbox[k, :3] - eps, axis=1)
        touch[k] = False
        hiders.append(tuple(np.flatnonzero(touch).tolist()))
    wall_layer = np.concatenate(wl)
    wall_d = np.concatenate(wd)
    n_layers = len(layers)
    wall_start = np.searchsorted(wall_layer, np.arange(n_layers + 1))
    tri_start = np.searchsorted(tri_layer, np.arange(n_layers + 1))
    index = {l.name: k for k, l in enumerate(layers)}
    covered = np.zeros(n_layers)
    for l in layers:
        if l.parent is not None:
            covered[index[l.parent]] += abs(polys[index[l.name]].area)
    return Surfaces(extent, np.concatenate(wp0), wall_d, np.concatenate(wn), np.concatenate(wz),
                    wall_layer, np.sqrt((wall_d ** 2).sum(axis=1)), wall_start, tri, np.concatenate(tz),
                    tri_layer, tri_area, tri_start, roof_area, np.minimum(covered, roof_area),
                    tuple(polys), bbox, tuple(hiders))


def _draw(s: Surfaces, count: int, face_w: tuple[np.ndarray, np.ndarray], rng):
    """``count`` points on the faces (density ∝ area x weight).

    Returns points, outward normals and, per layer, the index ranges of its wall and roof points
    (faces are stored layer by layer, so each layer's points are two contiguous runs)."""
    wall_area = s.wall_len * (s.wall_z[:, 1] - s.wall_z[:, 0])
    p = np.concatenate([wall_area * face_w[0], s.tri_area * face_w[1]])
    total = p.sum()
    if total <= 0:
        p = np.concatenate([wall_area, s.tri_area])
        total = p.sum()
    counts = rng.multinomial(count, p / total)
    nw = len(wall_area)
    wi = np.repeat(np.arange(nw), counts[:nw])
    ti = np.repeat(np.arange(len(s.tri)), counts[nw:])
    # walls: uniform along the edge and in height
    tu = rng.random((len(wi), 2))
    z0, z1 = s.wall_z[wi, 0], s.wall_z[wi, 1]
    pts = np.empty((len(wi) + len(ti), 3))
    pts[: len(wi), :2] = s.wall_p0[wi] + tu[:, :1] * s.wall_d[wi]
    pts[: len(wi), 2] = z0 + tu[:, 1] * (z1 - z0)
    # roof triangles: uniform barycentric
    r = rng.random((len(ti), 2))
    flip = r.sum(axis=1) > 1
    r[flip] = 1 - r[flip]
    tr = s.tri[ti]
    pts[len(wi):, :2] = tr[:, 0] + r[:, :1] * (tr[:, 1] - tr[:, 0]) + r[:, 1:] * (tr[:, 2] - tr[:, 0])
    pts[len(wi):, 2] = s.tri_z[ti]
    nrm = np.zeros_like(pts)
    nrm[: len(wi), :2] = s.wall_n[wi]
    nrm[len(wi):, 2] = 1.0
    cw = np.concatenate([[0], np.cumsum(counts[:nw])])[s.wall_start]
    ct = len(wi) + np.concatenate([[0], np.cumsum(counts[nw:])])[s.tri_start]
    runs = [(cw[k], cw[k + 1], ct[k], ct[k + 1]) for k in range(len(s.polys))]
    return pts, nrm, runs


def visible(s: Surfaces, pts: np.ndarray, nrm: np.ndarray, runs) -> np.ndarray:
    """Mask of points not hidden inside another prism (tested a hair outside their face)."""
    q = pts + (1e-5 * s.extent) * nrm
    keep = np.ones(len(pts), dtype=bool)
    for k, hiders in enumerate(s.hiders):
        if not hiders:
            continue
        w0, w1, t0, t1 = runs[k]
        idx = np.concatenate([np.arange(w0, w1), np.arange(t0, t1)])
        for j in hiders:
            if len(idx) == 0:
                break
            b = s.bbox[j]
            qi = q[idx]
            m = ((qi[:, 0] > b[0]) & (qi[:, 0] < b[3]) & (qi[:, 1] > b[1]) & (qi[:, 1] < b[4])
                 & (qi[:, 2] > b[2]) & (qi[:, 2] < b[5]))
            if not m.any():
                continue
            cand = idx[m]
            hidden = shapely.contains_xy(s.polys[j], q[cand, 0], q[cand, 1])
            if hidden.any():
                keep[cand[hidden]] = False
                idx = idx[keep[idx]]
    return keep


def surface_points(s: Surfaces, count: int, rng, cfg) -> np.ndarray:
    """``count`` visible surface points with random per-face density.

    The first draw is enlarged by the expected hidden share (roof under children); at most three
    top-up draws follow, and in the degenerate case of a tiny visible share, points repeat."""
    nw = len(s.wall_p0)
    wall_factor = rng.uniform(*cfg.wall_weight)
    w_wall = rng.uniform(*cfg.face_weight, size=nw) * wall_factor
    roof_w = rng.uniform(*cfg.face_weight, size=len(s.roof_area))
    face_w = (w_wall, roof_w[s.tri_layer])
    wall_area = s.wall_len * (s.wall_z[:, 1] - s.wall_z[:, 0])
    total = float(wall_area @ w_wall + s.roof_area @ roof_w)
    share = 1.0 - float(s.covered_area @ roof_w) / total if total > 0 else 1.0
    got: list[np.ndarray] = []
    have = 0
    draw = int(math.ceil(count / max(share, 0.05) * 1.03)) + 8
    for _ in range(4):
        pts, nrm, runs = _draw(s, draw, face_w, rng)
        pts = pts[visible(s, pts, nrm, runs)]
        got.append(pts)
        have += len(pts)
        if have >= count:
            break
        share = max(len(pts) / max(draw, 1), 0.05)
        draw = int(math.ceil((count - have) / share * 1.1)) + 8
    out = np.concatenate(got) if len(got) > 1 else got[0]
    if len(out) >= count:
        return out[:count]
    if len(out) == 0:  # cannot happen for valid programs (roots' walls are always visible)
        raise ValueError("program has no visible surface")
    return out[rng.integers(0, len(out), size=count)]


def drop_holes(pts: np.ndarray, ratio: float, anchors: int, rng) -> np.ndarray:
    """Remove ``ratio`` of the points in holes around ``anchors`` random points.

    Each anchor gets a random relative radius; the points nearest to any anchor in that
    anisotropic sense (distance / radius) go, so holes differ in size."""
    n_drop = int(round(ratio * len(pts)))
    if n_drop <= 0:
        return pts
    centres = pts[rng.integers(0, len(pts), size=anchors)]
    radius = rng.uniform(0.5, 1.5, size=anchors)
    d = np.full(len(pts), np.inf)
    for c, r in zip(centres, radius):
        diff = pts - c
        np.minimum(d, np.einsum("ij,ij->i", diff, diff) / (r * r), out=d)
    keep = np.ones(len(pts), dtype=bool)
    keep[np.argpartition(d, n_drop - 1)[:n_drop]] = False
    return pts[keep]


def perlin_like(unit: np.ndarray, cells: int, rng) -> np.ndarray:
    """Smooth random 3-vector field in [-1, 1] at ``unit`` coordinates in [0, 1]^3: random
    lattice vectors blended with a quintic fade (value noise, Perlin's interpolation)."""
    lat = rng.uniform(-1.0, 1.0, size=(cells + 1, cells + 1, cells + 1, 3))
    g = np.clip(unit, 0.0, 1.0) * cells
    i = np.minimum(g.astype(np.int64), cells - 1)
    f = g - i
    u = f * f * f * (f * (f * 6 - 15) + 10)
    out = np.zeros((len(unit), 3))
    for dx in (0, 1):
        wx = u[:, 0] if dx else 1 - u[:, 0]
        for dy in (0, 1):
            wy = u[:, 1] if dy else 1 - u[:, 1]
            for dz in (0, 1):
                wz = u[:, 2] if dz else 1 - u[:, 2]
                out += (wx * wy * wz)[:, None] * lat[i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz]
    peak = np.abs(out).max()
    return out / peak if peak > 0 else out


def add_noise(pts: np.ndarray, extent: float, rng, cfg) -> np.ndarray:
    amp = cfg.noise_scale * extent
    if amp <= 0 or len(pts) == 0:
        return pts
    if rng.random() < cfg.perlin_prob:
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        unit = (pts - lo) / max(float((hi - lo).max()), 1e-12)
        cells = int(rng.integers(cfg.perlin_cells[0], cfg.perlin_cells[1] + 1))
        return pts + amp * perlin_like(unit, cells, rng)
    return pts + rng.uniform(-amp, amp, size=pts.shape)


def _footprint(program: Program):
    return shapely.union_all([Polygon(l.contour) for l in program.roots()])


def ground_points(program: Program, count: int, extent: float, rng, cfg) -> np.ndarray:
    """Points on the ground around the building: inside its footprint's convex hull or bounding
    box expanded by ``ground_margin`` of the extent, outside the footprint itself."""
    if count <= 0:
        return np.zeros((0, 3))
    fp = _footprint(program)
    margin = rng.uniform(*cfg.ground_margin) * extent
    region = (fp.convex_hull if rng.random() < 0.5 else shapely.box(*fp.bounds)).buffer(margin, join_style="mitre")
    x0, y0, x1, y1 = region.bounds
    shapely.prepare(region)
    shapely.prepare(fp)
    out = []
    have = 0
    for _ in range(8):
        xy = rng.uniform([x0, y0], [x1, y1], size=(2 * count, 2))
        ok = shapely.contains_xy(region, xy[:, 0], xy[:, 1]) & ~shapely.contains_xy(fp, xy[:, 0], xy[:, 1])
        out.append(xy[ok])
        have += int(ok.sum())
        if have >= count:
            break
    xy = np.concatenate(out)[:count]
    tilt = rng.normal(0.0, 0.02, size=2)  # a gently sloping terrain
    z = program.ground_z + (xy - xy.mean(axis=0)) @ tilt if len(xy) else np.zeros(0)
    return np.column_stack([xy, z])


def outlier_points(program: Program, count: int, extent: float, rng, cfg) -> np.ndarray:
    """Clutter near the building: tree-like blobs, car-sized boxes and scattered points."""
    if count <= 0:
        return np.zeros((0, 3))
    fp = _footprint(program)
    x0, y0, x1, y1 = fp.buffer(0.3 * extent).bounds
    z0 = program.ground_z
    shapely.prepare(fp)
    n_scatter = count // 3
    n_obj = count - n_scatter
    parts = [np.column_stack([rng.uniform(x0, x1, n_scatter), rng.uniform(y0, y1, n_scatter),
                              z0 + rng.uniform(0, program.max_height * 1.2 + 2.0, n_scatter)])]
    n_objects = int(rng.integers(1, 6))
    sizes = np.diff(np.round(np.linspace(0, n_obj, n_objects + 1)).astype(int))
    for k in sizes:
        for _ in range(10):  # a centre outside the footprint
            c = rng.uniform([x0, y0], [x1, y1])
            if not shapely.contains_xy(fp, c[0], c[1]):
                break
        if rng.random() < 0.6:  # tree: ellipsoid crown on a trunk
            r = rng.uniform(1.5, 4.0)
            v = rng.normal(size=(k, 3))
            v /= np.linalg.norm(v, axis=1, keepdims=True) + 1e-12
            v *= rng.random((k, 1)) ** (1 / 3) * [r, r, r * rng.uniform(0.8, 1.4)]
            parts.append(v + [c[0], c[1], z0 + r + rng.uniform(1.5, 5.0)])
        else:  # car: surface of a small box
            dims = np.array([rng.uniform(3.8, 5.0), rng.uniform(1.6, 2.0), rng.uniform(1.3, 1.8)])
            p = rng.random((k, 3))
            axis = rng.integers(0, 3, size=k)
            p[np.arange(k), axis] = rng.integers(0, 2, size=k)
            a = rng.uniform(0, math.pi)
            xy = (p[:, :2] - 0.5) * dims[:2] @ np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
            parts.append(np.column_stack([xy + c, z0 + p[:, 2] * dims[2]]))
    return np.concatenate(parts)


def sample_points(program: Program, rng: np.random.Generator, cfg=None) -> np.ndarray:
    """An augmented point cloud of ``program``: (N, 3) float32 in the program's frame."""
    from .config import SynthConfig

    cfg = cfg or SynthConfig()
    s = surfaces(program)
    n = int(rng.integers(cfg.n_points[0], cfg.n_points[1] + 1))
    n_ground = int(round(rng.uniform(*cfg.ground_frac) * n)) if rng.random() < cfg.ground_prob else 0
    n_out = int(round(rng.uniform(*cfg.outlier_frac) * n)) if rng.random() < cfg.outlier_prob else 0
    n_b = n - n_ground - n_out
    ratio = rng.uniform(*cfg.incomplete_ratio)
    anchors = int(rng.integers(cfg.incomplete_anchors[0], cfg.incomplete_anchors[1] + 1))
    m = max(cfg.oversample * n_b, int(math.ceil(n_b / max(1.0 - ratio, 1e-3))) + 1)
    pts = surface_points(s, m, rng, cfg)
    pts = drop_holes(pts, ratio, anchors, rng)
    pts = pts[rng.choice(len(pts), size=n_b, replace=False)]
    pts = add_noise(pts, s.extent, rng, cfg)
    extra = [ground_points(program, n_ground, s.extent, rng, cfg), outlier_points(program, n_out, s.extent, rng, cfg)]
    if n_ground or n_out:
        g = np.concatenate(extra)
        g = add_noise(g, s.extent, rng, cfg) if len(g) else g
        pts = np.concatenate([pts, g])
        if len(pts) < n:  # ground rejection sampling came up short: pad with building points
            pts = np.concatenate([pts, pts[rng.integers(0, len(pts), size=n - len(pts))]])
    pts = pts[rng.permutation(len(pts))]
    return pts.astype(np.float32)
