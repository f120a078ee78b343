"""The airborne scan of the demo city and the files it writes.

Sampling: roofs and sensor-facing walls of each building's outer surface (density from the flight
geometry), uniform ground outside the footprints, street and yard trees with multiple returns,
parked cars and a few outliers, then noise. Writers: the LAZ tiles (points in acquisition order,
with GPS time, scan angle, strip id and intensity), the GeoPackage footprint register and the
``truth.jsonl`` programs. The LAZ files are byte-identical for the same seed and options.
"""
from __future__ import annotations

import datetime
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import shapely
from shapely.geometry import Point, Polygon
from shapely.strtree import STRtree

from ..dsl import Program, program_to_json
from .city_layout import _Building

if TYPE_CHECKING:
    from .city import CityConfig

CRS = "EPSG:28992"
FOOTPRINTS_LAYER = "footprints"
GROUND_CLASS, BUILDING_CLASS, UNCLASSIFIED_CLASS, VEGETATION_CLASS, NOISE_CLASS = 2, 6, 1, 5, 7
_SURVEY_DATE = datetime.date(2024, 3, 15)  # fixed: the LAS header date must not depend on today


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
    """Roof and wall triangles of every layer's solid (world metres, outward normals; a pitched
    layer's sloped faces and walls up to its roof line), the layer of each and whether it is a
    roof."""
    import mapbox_earcut

    base, top = program.base_z(), program.top_z()
    tris, layer, roof = [], [], []
    for li, l in enumerate(program.layers):
        c = np.asarray(l.contour, float)
        n = len(c)
        z0, z1 = base[l.name], top[l.name]
        if l.pitched:  # the exact solid of its roof: sloped faces, gable ends, walls; no bottom
            from ..compiler.roofs import layer_solid

            verts, faces, _ = layer_solid(c - c[0], 0.0, float(l.h), l.roof)
            t = (verts + (c[0, 0], c[0, 1], z0))[faces]
            nz = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])[:, 2]
            t, up = t[nz > -1e-9], nz[nz > -1e-9] > 1e-9
            tris.append(t)
            layer.append(np.full(len(t), li))
            roof.append(up)
            continue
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
    """False for points inside another layer's solid (below its roof where it is pitched): a roof
    under the layer standing on it, the walls shared by touching or overlapping layers. Coplanar roofs of overlapping layers count once
    (the lower layer index keeps them). What is left is the outer surface the compiler would make."""
    keep = np.ones(len(xyz), bool)
    base, top = program.base_z(), program.top_z()
    for j, l in enumerate(program.layers):
        z0, z1, z = base[l.name], top[l.name], xyz[:, 2]
        if l.pitched:  # inside: above the base, below the roof surface
            from ..compiler.roofs import roof_shape

            o = np.asarray(l.contour[0], float)
            r = roof_shape(np.asarray(l.contour, float) - o, l.roof).value(xyz[:, :2] - o)
            m = keep & (layer != j) & (z >= z0 - eps) & (z < z1 + r - eps)
        else:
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

