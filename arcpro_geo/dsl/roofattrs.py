"""Roof attributes of a program, computed from the program alone (no mesh).

Each roof type's surface over its layer is ``z = eave + rise * f(x, y)`` with the unit shape
``f`` of the compiler's constructions (docs/compiler.md), ``d_k(p)`` being the distance of ``p``
from the line of contour edge k (positive inside):

* shed on edge k: ``f = (d_k - a) / (b - a)``, ``[a, b]`` the range of ``d_k`` over the vertices;
* gable along edge k: ``f = 1 - |d_k - m| / (m - a)``, ``m = (a + b) / 2``;
* hip: ``f = min_i d_i / r``, ``r`` the contour's inradius (its largest inscribed circle);
* pyramid: ``f = min_i d_i / d_i(c)``, ``c`` the contour's area centroid (the apex above it).

Pitch of a layer (degrees): ``atan(rise / run)`` with the run the horizontal distance from the
eave to the ridge or apex: ``b - a`` (the full width across edge k) for a shed, ``(b - a) / 2``
for a gable, ``r`` for a hip and ``min_i d_i(c)`` (the steepest face) for a pyramid.

The building's roof surface is what one sees from above: at each point of the footprint, the
highest surface of the layers over it. It is sampled on a regular grid (:data:`GRID_SAMPLES`
points over the roots' bounding box; the contour vertices are added for the minimum, the maximum
is exact), which gives the 3DBAG-like heights and the visible share of each layer and plane.
"""
from __future__ import annotations

import math

import numpy as np

from .program import Layer, Program
from .roofgeom import area_centroid, edge_distances, edge_frames, inradius

GRID_SAMPLES = 4096
#: A roof type counts towards a building's roof-type code when it covers this share of the roof.
MIN_ROOF_SHARE = 0.05
#: CityGML roof type codes (SIG3D code list ``_AbstractBuilding_roofType``).
ROOF_TYPE_CODES = {"flat": 1000, "shed": 1010, "gable": 1030, "hip": 1040, "pyramid": 1070}
COMBINATION_CODE = 1130


class LayerRoof:
    """The roof surface of one layer: height above its eave and the plane at points, its planes'
    slopes and downhill directions, its pitch."""

    def __init__(self, layer: Layer):
        self.layer = layer
        self.c = np.asarray(layer.contour, dtype=np.float64)
        roof = layer.roof
        self.type = "flat" if roof is None else roof.type
        self.rise = 0.0 if roof is None or self.type == "flat" else float(roof.rise)
        self.edge = 0 if roof is None else int(roof.edge)
        a, n = edge_frames(self.c)
        self.normals = n
        if self.type in ("shed", "gable"):
            dv = edge_distances(self.c, self.c)[:, self.edge]
            self.a, self.b = float(dv.min()), float(dv.max())
            width = max(self.b - self.a, 1e-300)
            self.run = width if self.type == "shed" else width / 2
        elif self.type == "hip":
            self.run = self.r = max(inradius(self.c), 1e-300)
        elif self.type == "pyramid":
            self.dc = np.maximum(edge_distances(self.c, area_centroid(self.c)[None])[0], 1e-300)
            self.run = float(self.dc.min())
        else:
            self.run = math.inf

    @property
    def pitch_deg(self) -> float:
        return 0.0 if self.type == "flat" else math.degrees(math.atan2(self.rise, self.run))

    @property
    def n_planes(self) -> int:
        return {"flat": 1, "shed": 1, "gable": 2}.get(self.type, len(self.c))

    def surface(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Height above the eave (N,) and plane index (N,) at points inside the contour."""
        N = len(xy)
        if self.type == "flat":
            return np.zeros(N), np.zeros(N, dtype=np.int64)
        if self.type in ("shed", "gable"):
            dk = edge_distances(self.c, xy)[:, self.edge]
            if self.type == "shed":
                f = (dk - self.a) / max(self.b - self.a, 1e-300)
                return self.rise * np.clip(f, 0, 1), np.zeros(N, dtype=np.int64)
            m = 0.5 * (self.a + self.b)
            f = 1.0 - np.abs(dk - m) / max(m - self.a, 1e-300)
            return self.rise * np.clip(f, 0, 1), (dk > m).astype(np.int64)
        d = edge_distances(self.c, xy)
        scaled = d / self.r if self.type == "hip" else d / self.dc[None]
        i = scaled.argmin(axis=1)
        return self.rise * np.clip(scaled[np.arange(N), i], 0, 1), i

    def plane(self, i: int) -> tuple[float, float | None]:
        """Slope (degrees) and azimuth (degrees clockwise from +y, the direction the plane faces,
        i.e. downhill; None for a flat plane) of plane ``i``."""
        if self.type == "flat":
            return 0.0, None
        if self.type in ("shed", "gable"):
            down = -self.normals[self.edge] if (self.type == "shed" or i == 0) else self.normals[self.edge]
            slope = math.atan2(self.rise, self.run)
        else:
            down = -self.normals[i]
            slope = math.atan2(self.rise, self.r if self.type == "hip" else float(self.dc[i]))
        return math.degrees(slope), math.degrees(math.atan2(down[0], down[1])) % 360.0


def _inside(c: np.ndarray, xy: np.ndarray) -> np.ndarray:
    from shapely import contains_xy
    from shapely.geometry import Polygon

    return contains_xy(Polygon(c), xy[:, 0], xy[:, 1])


def roof_attributes(program: Program) -> dict:
    """Per-layer ``roofs``, ``pitches``, ``rises`` (statement order) and the building's ``roof``,
    ``pitch``, ``roof_type``, ``h_roof_min/max/50p/70p``, ``roof_n_planes``, ``slope``,
    ``azimuth`` (see docs/dsl.md, "Roof attributes")."""
    layers = program.layers
    roofs = [LayerRoof(l) for l in layers]
    out = {"roofs": [r.type for r in roofs], "pitches": [r.pitch_deg for r in roofs], "rises": [r.rise for r in roofs]}
    if not layers:
        return dict(out, roof=None, pitch=None, roof_type=None, h_roof_min=None, h_roof_max=None,
                    h_roof_50p=None, h_roof_70p=None, roof_n_planes=0, slope=None, azimuth=None)
    base = program.base_z()
    eave = np.array([base[l.name] + l.h - program.ground_z for l in layers])
    pts = np.vstack([r.c for r in roofs])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = np.maximum(hi - lo, 1e-12)
    step = math.sqrt(span[0] * span[1] / GRID_SAMPLES) or float(span.max()) / 64
    xs = np.arange(lo[0] + step / 2, hi[0], step)
    ys = np.arange(lo[1] + step / 2, hi[1], step)
    grid = np.column_stack([g.ravel() for g in np.meshgrid(xs, ys)]) if len(xs) and len(ys) else np.empty((0, 2))
    # contour vertices pulled a hair inside their layer, for the lowest eave
    verts = np.vstack([r.c + 1e-9 * (r.c.mean(axis=0) - r.c) for r in roofs])
    xy = np.vstack([grid, verts])
    z = np.full(len(xy), -np.inf)
    who = np.full(len(xy), -1)
    plane = np.zeros(len(xy), dtype=np.int64)
    for i, r in enumerate(roofs):
        ins = _inside(r.c, xy)
        if not ins.any():
            continue
        dz, pl = r.surface(xy[ins])
        zi = eave[i] + dz
        better = zi > z[ins]
        idx = np.nonzero(ins)[0][better]
        z[idx], who[idx], plane[idx] = zi[better], i, pl[better]
    if not (who >= 0).any():
        # no sample falls inside any layer (contours of next to no area, e.g. a predicted sliver
        # of a few mm2): each contour vertex stands for its own layer at its eave
        owner = np.concatenate([np.full(len(r.c), i) for i, r in enumerate(roofs)])
        who[len(grid):], z[len(grid):], plane[len(grid):] = owner, eave[owner], 0
    on = who >= 0
    g_on = on[:len(grid)]
    zg, wg, pg = z[:len(grid)][g_on], who[:len(grid)][g_on], plane[:len(grid)][g_on]
    if len(zg) == 0:  # a footprint too thin for the grid: the vertices stand in
        zg, wg, pg = z[on], who[on], plane[on]
    share = np.bincount(wg, minlength=len(layers)) / max(len(wg), 1)
    top = int(np.argmax(share + 1e-9 * eave))       # largest visible roof, ties to the highest
    types = {roofs[i].type for i in range(len(layers)) if share[i] >= MIN_ROOF_SHARE} or {roofs[top].type}
    key = wg * (max(r.n_planes for r in roofs) + 1) + pg
    vals, counts = np.unique(key, return_counts=True)
    dom = int(vals[np.argmax(counts)])
    dl, dp = divmod(dom, max(r.n_planes for r in roofs) + 1)
    slope, azimuth = roofs[dl].plane(dp)
    return dict(
        out, roof=roofs[top].type, pitch=roofs[top].pitch_deg,
        roof_type=ROOF_TYPE_CODES[next(iter(types))] if len(types) == 1 else COMBINATION_CODE,
        h_roof_min=float(min(z[on].min(), zg.min())), h_roof_max=float((eave + [r.rise for r in roofs]).max()),
        h_roof_50p=float(np.percentile(zg, 50)), h_roof_70p=float(np.percentile(zg, 70)),
        roof_n_planes=int(len(vals)), slope=slope, azimuth=azimuth,
    )
