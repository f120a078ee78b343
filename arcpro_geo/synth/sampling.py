"""Point sampling and augmentation (paper §5.1 and the supplement's "multi-view aerial images").

A program's exterior surface is sampled analytically, without the boolean union: every flat layer
contributes its walls (one quad per contour edge) and its roof (its contour, triangulated by
earcut); a layer with a pitched roof contributes the triangles of its exact solid
(:func:`arcpro_geo.compiler.roofs.layer_solid`: sloped roof faces, gable ends, walls); ground faces
are never sampled. A sample on a face is kept only if it is visible from outside, i.e. nudged a
hair along the face's outward normal it does not land inside another layer's solid, under its
roof where it has one (this removes the parts of a roof under its children, walls shared by
touching siblings or roots, faces inside overlapping roots, and a dormer's walls below its
parent's roof). Then, in order:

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
from .config import DEFAULT_CONFIG, SynthConfig


@dataclass(frozen=True)
class Surfaces:
    """Flat face tables of a program's layer solids (world metres), layer by layer."""

    extent: float  # largest side of the building's 3D bounding box
    walls: np.ndarray  # (W, 8) per contour edge of a flat layer: x0, y0, dx, dy, z0, h, nx, ny (outward normal)
    wall_area: np.ndarray  # (W,)
    wall_start: np.ndarray  # (L + 1,) first wall row of each layer
    tris: np.ndarray  # (T, 12) triangles: a (3), e1 (3), e2 (3), outward unit normal (3)
    tri_area: np.ndarray  # (T,)
    tri_layer: np.ndarray  # (T,)
    tri_wall: np.ndarray  # (T,) bool: a wall triangle of a pitched layer (its walls are not quads)
    tri_start: np.ndarray  # (L + 1,) first triangle row of each layer
    roof_area: np.ndarray  # (L,)
    covered_area: np.ndarray  # (L,) roof area under the layer's children (hidden)
    polys: tuple  # (L,) prepared shapely polygons, for the visibility test
    bbox: np.ndarray  # (L, 6) xmin, ymin, zmin, xmax, ymax, zmax
    hiders: tuple  # (L,) indices of the other solids whose box touches layer l's box
    roof_planes: tuple  # (L,) None for a flat layer, else (eave z, (K, 3) planes a, b, c in world xy)


def _tri_rows(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1, e2 = b - a, c - a
    cross = np.cross(e1, e2)
    norm = np.linalg.norm(cross, axis=1)
    rows = np.concatenate([a, e1, e2, cross / np.where(norm > 0, norm, 1.0)[:, None]], axis=1)
    return rows, 0.5 * norm


def _pitched_faces(layer, z0: float):
    """Roof and wall triangles of a pitched layer (its exact solid, ground faces left out) and
    its roof planes in world xy."""
    from arcpro_geo.compiler.roofs import layer_solid

    xy = np.asarray(layer.contour, dtype=np.float64)
    o = xy[0]
    verts, faces, shape = layer_solid(xy - o, 0.0, float(layer.h), layer.roof)
    verts = verts + (o[0], o[1], z0)
    rows, area = _tri_rows(verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]])
    up = rows[:, 11]
    keep = (up > -0.5) & (area > 0)
    planes = shape.planes.copy()
    planes[:, 2] -= planes[:, 0] * o[0] + planes[:, 1] * o[1]
    return rows[keep], area[keep], np.abs(up[keep]) < 1e-6, (z0 + float(layer.h), planes)


def surfaces(program: Program) -> Surfaces:
    layers = program.layers
    n_layers = len(layers)
    base = program.base_z()
    walls, tris, tri_areas, tri_walls = [], [], [], []
    wall_start, tri_start = [0], [0]
    polys, bbox, planes = [], np.zeros((n_layers, 6)), []
    index = {l.name: k for k, l in enumerate(layers)}
    covered = np.zeros(n_layers)
    for k, layer in enumerate(layers):
        xy = np.asarray(layer.contour, dtype=np.float64)
        n = len(xy)
        z0 = base[layer.name]
        z1 = z0 + layer.h
        if layer.pitched:
            rows, area, is_wall, pl = _pitched_faces(layer, z0)
            walls.append(np.zeros((0, 8)))
            wall_start.append(wall_start[-1])
            tris.append(rows)
            tri_areas.append(area)
            tri_walls.append(is_wall)
            tri_start.append(tri_start[-1] + len(rows))
            planes.append(pl)
            z1 += float(layer.roof.rise)
        else:
            d = np.concatenate([xy[1:], xy[:1]]) - xy
            length = np.sqrt((d * d).sum(axis=1))
            w = np.empty((n, 8))
            w[:, 0:2], w[:, 2:4], w[:, 4], w[:, 5] = xy, d, z0, layer.h
            w[:, 6], w[:, 7] = d[:, 1] / length, -d[:, 0] / length
            walls.append(w)
            wall_start.append(wall_start[-1] + n)
            idx = np.asarray(mapbox_earcut.triangulate_float64(xy, np.array([n], dtype=np.uint32)), dtype=np.int64)
            t = xy[idx.reshape(-1, 3)]
            tt = np.zeros((len(t), 12))
            tt[:, 0:2], tt[:, 3:5], tt[:, 6:8], tt[:, 2], tt[:, 11] = t[:, 0], t[:, 1] - t[:, 0], t[:, 2] - t[:, 0], z1, 1.0
            tris.append(tt)
            tri_areas.append(0.5 * np.abs(tt[:, 3] * tt[:, 7] - tt[:, 4] * tt[:, 6]))
            tri_walls.append(np.zeros(len(t), dtype=bool))
            tri_start.append(tri_start[-1] + len(t))
            planes.append(None)
        poly = Polygon(xy)
        shapely.prepare(poly)
        polys.append(poly)
        bbox[k] = [*xy.min(axis=0), z0, *xy.max(axis=0), z1]
        if layer.parent is not None:
            covered[index[layer.parent]] += poly.area
    walls_a, tris_a = np.concatenate(walls), np.concatenate(tris)
    wall_area = np.sqrt(walls_a[:, 2] ** 2 + walls_a[:, 3] ** 2) * walls_a[:, 5]
    tri_area = np.concatenate(tri_areas)
    tri_wall = np.concatenate(tri_walls)
    tri_start_a = np.asarray(tri_start)
    tri_layer = np.repeat(np.arange(n_layers), np.diff(tri_start_a))
    roof_area = np.bincount(tri_layer, weights=np.where(tri_wall, 0.0, tri_area), minlength=n_layers)
    lo, hi = bbox[:, :3].min(axis=0), bbox[:, 3:].max(axis=0)
    extent = float((hi - lo).max())
    eps = 1e-6 * extent
    touch = (np.all(bbox[None, :, :3] <= bbox[:, None, 3:] + eps, axis=2)
             & np.all(bbox[None, :, 3:] >= bbox[:, None, :3] - eps, axis=2))
    np.fill_diagonal(touch, False)
    hiders = tuple(tuple(np.flatnonzero(row).tolist()) for row in touch)
    return Surfaces(extent, walls_a, wall_area, np.asarray(wall_start), tris_a, tri_area, tri_layer, tri_wall,
                    tri_start_a, roof_area, np.minimum(covered, roof_area), tuple(polys), bbox, hiders, tuple(planes))


def _draw(s: Surfaces, count: int, face_w: tuple[np.ndarray, np.ndarray], rng):
    """``count`` points on the faces (density ∝ area x weight).

    Returns the points, the wall points' outward normals (x, y) and, per layer, the index ranges
    of its wall and triangle points (faces are stored layer by layer, so each layer's points form
    two contiguous runs: walls first, all triangles after all walls)."""
    p = np.concatenate([s.wall_area * face_w[0], s.tri_area * face_w[1]])
    total = p.sum()
    if total <= 0:
        p = np.concatenate([s.wall_area, s.tri_area])
        total = p.sum()
    counts = rng.multinomial(count, p / total)
    nw = len(s.wall_area)
    W = s.walls[np.repeat(np.arange(nw), counts[:nw])]
    T = s.tris[np.repeat(np.arange(len(s.tri_area)), counts[nw:])]
    n_w = len(W)
    pts = np.empty((n_w + len(T), 3))
    u = rng.random((n_w, 2))
    pts[:n_w, 0] = W[:, 0] + u[:, 0] * W[:, 2]  # uniform along the edge ...
    pts[:n_w, 1] = W[:, 1] + u[:, 0] * W[:, 3]
    pts[:n_w, 2] = W[:, 4] + u[:, 1] * W[:, 5]  # ... and in height
    r = rng.random((len(T), 2))
    flip = r[:, 0] + r[:, 1] > 1  # uniform barycentric coordinates on the triangle
    r[flip] = 1 - r[flip]
    pts[n_w:] = T[:, 0:3] + r[:, 0:1] * T[:, 3:6] + r[:, 1:2] * T[:, 6:9]
    normals = np.concatenate([np.column_stack([W[:, 6:8], np.zeros(n_w)]), T[:, 9:12]])
    cw = np.concatenate([[0], np.cumsum(counts[:nw])])[s.wall_start]
    ct = n_w + np.concatenate([[0], np.cumsum(counts[nw:])])[s.tri_start]
    runs = [(int(cw[k]), int(cw[k + 1]), int(ct[k]), int(ct[k + 1])) for k in range(len(s.polys))]
    return pts, normals, runs


def visible(s: Surfaces, pts: np.ndarray, normals: np.ndarray, runs) -> np.ndarray:
    """Mask of points not hidden inside another layer's solid, tested a hair (10^-5 of the
    extent) outside their face along its outward normal (upward for flat roofs, horizontal for
    walls, both for sloped roofs, which are seen from above and from their downhill side)."""
    eps = 1e-5 * s.extent
    keep = np.ones(len(pts), dtype=bool)
    for k, hiders in enumerate(s.hiders):
        if not hiders:
            continue
        w0, w1, t0, t1 = runs[k]
        nudged = [(a, pts[a:b] + eps * normals[a:b]) for a, b in ((w0, w1), (t0, t1)) if b > a]
        for j in hiders:
            b = s.bbox[j]
            for start, q in nudged:
                m = ((q[:, 0] > b[0]) & (q[:, 0] < b[3]) & (q[:, 1] > b[1]) & (q[:, 1] < b[4])
                     & (q[:, 2] > b[2]) & (q[:, 2] < b[5]))
                cand = np.flatnonzero(m)
                if len(cand) == 0:
                    continue
                if s.roof_planes[j] is not None:  # under j's roof, not just inside its box
                    eave, pl = s.roof_planes[j]
                    r = (q[cand, :2] @ pl[:, :2].T + pl[:, 2]).min(axis=1)
                    cand = cand[q[cand, 2] < eave + r]
                    if len(cand) == 0:
                        continue
                hidden = shapely.contains_xy(s.polys[j], q[cand, 0], q[cand, 1])
                keep[start + cand[hidden]] = False
    return keep


def surface_points(s: Surfaces, count: int, rng, cfg, minimum: int | None = None) -> np.ndarray:
    """About ``count`` visible surface points (at least ``minimum``) with random face density.

    The draw is enlarged by the expected hidden share (roofs under children); what other faces
    hide (shared walls, overlapping roots) is made up only when fewer than ``minimum`` remain,
    by at most three more draws, after which points repeat (a tiny visible share)."""
    minimum = count if minimum is None else min(minimum, count)
    nw = len(s.wall_area)
    wall_factor = rng.uniform(*cfg.wall_weight)
    w_wall = rng.uniform(*cfg.face_weight, size=nw) * wall_factor
    roof_w = rng.uniform(*cfg.face_weight, size=len(s.roof_area))
    tri_w = roof_w[s.tri_layer]
    n_pw = int(s.tri_wall.sum())
    if n_pw:  # walls of pitched layers (triangles): wall weights too (no draw for flat programs)
        tri_w = tri_w.copy()
        tri_w[s.tri_wall] = rng.uniform(*cfg.face_weight, size=n_pw) * wall_factor
    face_w = (w_wall, tri_w)
    total = float(s.wall_area @ w_wall + s.roof_area @ roof_w + s.tri_area[s.tri_wall] @ tri_w[s.tri_wall])
    share = 1.0 - float(s.covered_area @ roof_w) / total if total > 0 else 1.0
    got: list[np.ndarray] = []
    have = 0
    draw = int(math.ceil(count / max(share, 0.05)))
    for _ in range(4):
        pts, normals, runs = _draw(s, draw, face_w, rng)
        pts = pts[visible(s, pts, normals, runs)]
        got.append(pts)
        have += len(pts)
        if have >= minimum:
            break
        share = max(len(pts) / max(draw, 1), 0.05)
        draw = int(math.ceil((count - have) / share * 1.1)) + 8
    out = np.concatenate(got) if len(got) > 1 else got[0]
    if len(out) >= minimum:
        return out[:count]
    if len(out) == 0:  # cannot happen for valid programs (roots' walls are always visible)
        raise ValueError("program has no visible surface")
    return out[rng.integers(0, len(out), size=minimum)]


def drop_holes(pts: np.ndarray, ratio: float, anchors: int, rng) -> np.ndarray:
    """Remove ``ratio`` of the points in holes around ``anchors`` random points.

    Each anchor gets a random radius factor; the points with the smallest distance / factor to
    any anchor go, so holes differ in size."""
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
    lattice vectors blended with Perlin's quintic fade (value noise)."""
    g1 = cells + 1
    lat = rng.uniform(-1.0, 1.0, size=(g1 * g1 * g1, 3))
    g = np.clip(unit, 0.0, 1.0) * cells
    i = np.minimum(g.astype(np.int64), cells - 1)
    f = g - i
    u = f * f * f * (f * (f * 6 - 15) + 10)
    v = 1.0 - u
    flat = (i[:, 0] * g1 + i[:, 1]) * g1 + i[:, 2]
    out = np.zeros((len(unit), 3))
    for dx in (0, 1):
        wx = u[:, 0] if dx else v[:, 0]
        for dy in (0, 1):
            wxy = wx * (u[:, 1] if dy else v[:, 1])
            for dz in (0, 1):
                w = wxy * (u[:, 2] if dz else v[:, 2])
                out += w[:, None] * lat[flat + ((dx * g1 + dy) * g1 + dz)]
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
    roots = program.roots()
    if len(roots) == 1:
        return Polygon(roots[0].contour)
    return shapely.union_all([Polygon(l.contour) for l in roots])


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
    m = 0.3 * extent
    x0, y0, x1, y1 = np.asarray(fp.bounds) + [-m, -m, m, m]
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


def sample_points(program: Program, rng: np.random.Generator, cfg: SynthConfig = DEFAULT_CONFIG) -> np.ndarray:
    """An augmented point cloud of ``program``: (N, 3) float32 in the program's frame."""
    s = surfaces(program)
    n = int(rng.integers(cfg.n_points[0], cfg.n_points[1] + 1))
    n_ground = int(round(rng.uniform(*cfg.ground_frac) * n)) if rng.random() < cfg.ground_prob else 0
    n_out = int(round(rng.uniform(*cfg.outlier_frac) * n)) if rng.random() < cfg.outlier_prob else 0
    n_b = n - n_ground - n_out
    ratio = rng.uniform(*cfg.incomplete_ratio)
    anchors = int(rng.integers(cfg.incomplete_anchors[0], cfg.incomplete_anchors[1] + 1))
    need = int(math.ceil(n_b / max(1.0 - ratio, 1e-3))) + 1  # enough to keep N after the holes
    pts = surface_points(s, max(cfg.oversample * n_b, need), rng, cfg, minimum=need)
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
