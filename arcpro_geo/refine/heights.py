"""Learning-free height refit of a decoded program: each layer's eave height and roof rise fitted
to the points it should explain, the program's structure (layers, contours, roof types) kept.

The model decodes heights as tokens from a point set it sees voxelised and normalised; on real
airborne LiDAR its layers stand systematically off their points (docs/bench/delft_model_heights_no_refit.json:
19 % of Delft's root layers more than 1 m below them). Given the program, the heights are a small
linear problem, so they are solved, not predicted:

1. Every layer is given the points over the part of its contour that none of its children covers
   (its *exposed* region: the roof surface that layer alone shows from above).
2. Its roof surface there is ``z = eave + rise * f(x, y)`` with the unit shape ``f`` of its roof
   type and orienting edge (:mod:`arcpro_geo.refine.roof_fit`), so ``eave`` and ``rise`` follow
   from the same trimmed least-squares fit the fitted roof candidate uses (chimneys, trees and the
   walls of children drop out with the worst residuals). A pitched layer with fewer than
   ``MIN_PITCHED_POINTS`` points keeps its rise and only its eave moves; a fitted rise below
   ``MIN_RISE_M`` makes the roof flat (the points show no pitch); a rise steeper than
   ``MAX_PITCH_DEG`` is capped there.
3. A layer with fewer than ``MIN_POINTS`` points keeps the absolute eave height the model gave it.
4. Eave heights within ``LEVEL_TOL_M`` of each other are levelled (no sliver walls), then turned
   back into the program's relative heights, top-down; a layer that would end below its parent's
   top keeps ``MIN_LAYER_H_M`` above it (children stand on their parent's eave plane).

All in the building's frame: the points' z and the program's ground in the same units (metres).
The refit never decides alone: the model pass keeps the refitted or the decoded program, whichever
fits the points better (processing/modelpass.py).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from arcpro_geo.dsl import Layer, Program
from arcpro_geo.dsl.roofgeom import roof_run

from .parts_fit import LEVEL_TOL_M, level_heights
from .roof_fit import MAX_PITCH_DEG, MIN_RISE_M, _shape_columns, _trimmed_lsq

#: Fewest points over a layer's exposed region for its eave height to be refitted.
MIN_POINTS = 3
#: Fewest points for a pitched layer's rise to be refitted too (two unknowns and a trimmed fit).
MIN_PITCHED_POINTS = 8
#: The least a layer stands above its parent's top (m), as the priors keep it.
MIN_LAYER_H_M = 0.1


@dataclass(frozen=True)
class LayerChange:
    name: str
    n_points: int
    eave_before: float  # absolute eave height (program frame)
    eave_after: float
    rise_before: float
    rise_after: float
    roof_before: str
    roof_after: str

    @property
    def moved_m(self) -> float:
        return max(abs(self.eave_after - self.eave_before),
                   abs((self.eave_after + self.rise_after) - (self.eave_before + self.rise_before)))

    @property
    def changed(self) -> bool:
        return self.moved_m > 1e-9 or self.roof_before != self.roof_after


@dataclass(frozen=True)
class HeightRefit:
    program: Program  # the refitted program (``is`` the input where nothing changed)
    changes: tuple[LayerChange, ...]  # one per refitted layer
    n_layers: int = 0  # layers of the program (those with too few points are not refitted)

    @property
    def changed(self) -> bool:
        return any(c.changed for c in self.changes)

    @property
    def max_moved_m(self) -> float:
        return max((c.moved_m for c in self.changes), default=0.0)

    def summary(self) -> str:
        moved = sum(c.changed for c in self.changes)
        return (f"heights refitted to the points: {moved} of {max(self.n_layers, len(self.changes))} layers "
                f"moved, the most by {self.max_moved_m:.2f} m")


def exposed_regions(program: Program) -> dict[str, object]:
    """Layer name -> the part of its contour that none of its children covers (a shapely geometry,
    possibly empty)."""
    children = program.children_map()
    polys = {l.name: Polygon(l.contour) for l in program.layers}
    out = {}
    for layer in program.layers:
        region = polys[layer.name]
        kids = [polys[k] for k in children.get(layer.name, [])]
        if kids:
            region = region.difference(shapely.union_all(kids))
        out[layer.name] = region
    return out


def _roof_label(layer: Layer) -> str:
    return "flat" if layer.roof is None else layer.roof.type


def _trimmed_mean(z: np.ndarray) -> float:
    """The flat fit: the trimmed least-squares constant of ``z`` (``roof_fit``'s trimming)."""
    eave, _, _ = _trimmed_lsq(z, np.zeros((len(z), 1)), np.array([False]))
    return float(eave[0])


def _fit_layer(layer: Layer, xy: np.ndarray, z: np.ndarray) -> tuple[float, object]:
    """(absolute eave, roof) of ``layer`` fitted to the points ``xy``, ``z`` over its exposed region."""
    c = np.asarray(layer.contour, dtype=np.float64)
    roof = layer.roof
    if roof is None or not roof.pitched:
        return _trimmed_mean(z), roof
    F = _shape_columns(c, [(roof.type, roof.edge)], xy)
    if len(z) < MIN_PITCHED_POINTS:  # the rise as decoded; the eave alone: z - rise * f ~ eave
        return _trimmed_mean(z - roof.rise * F[:, 0]), roof
    eave, rise, _ = _trimmed_lsq(z, F, np.array([True]))
    e, r = float(eave[0]), float(rise[0])
    if not (math.isfinite(e) and math.isfinite(r)) or r < MIN_RISE_M:  # no pitch in the points: flat
        return _trimmed_mean(z), None
    cap = math.tan(math.radians(MAX_PITCH_DEG)) * roof_run(c, roof.type, roof.edge)
    if r > cap:  # capped, and the eave refitted under the capped rise
        r = float(cap)
        e = _trimmed_mean(z - r * F[:, 0])
    return e, dataclasses.replace(roof, rise=r)


def refit_heights(program: Program, pts: np.ndarray) -> HeightRefit:
    """``program`` with every layer's eave height (and roof rise) refitted to the points over its
    exposed region (see the module docstring); ``pts`` (N, 3) in the program's frame."""
    pts = np.asarray(pts, dtype=np.float64)
    if not program.layers or len(pts) < MIN_POINTS:
        return HeightRefit(program, (), len(program.layers))
    top = program.top_z()
    regions = exposed_regions(program)
    eaves = {l.name: top[l.name] for l in program.layers}  # absolute eave heights, as decoded
    roofs = {l.name: l.roof for l in program.layers}
    weights = {l.name: 1 for l in program.layers}
    changes = []
    for layer in program.layers:
        region = regions[layer.name]
        if region.is_empty:
            continue
        inside = shapely.contains_xy(region, pts[:, 0], pts[:, 1])
        n = int(inside.sum())
        if n < MIN_POINTS:
            continue
        eave, roof = _fit_layer(layer, pts[inside, :2], pts[inside, 2])
        if not math.isfinite(eave):
            continue
        eaves[layer.name], roofs[layer.name], weights[layer.name] = eave, roof, n
        changes.append((layer, n))
    if not changes:
        return HeightRefit(program, (), len(program.layers))
    names = [l.name for l in program.layers]
    levelled = dict(zip(names, level_heights([eaves[k] for k in names], [weights[k] for k in names])))
    fitted = {layer.name for layer, _ in changes}
    # top-down: each layer's height above its (refitted) parent's eave plane
    by_name = {l.name: l for l in program.layers}
    new_top: dict[str, float] = {}
    new_layers = {}
    for layer in program.bfs():
        below = program.ground_z if layer.parent is None else new_top[layer.parent]
        target = levelled[layer.name] if layer.name in fitted else eaves[layer.name]
        h = max(target - below, MIN_LAYER_H_M)
        new_top[layer.name] = below + h
        new_layers[layer.name] = dataclasses.replace(by_name[layer.name], h=float(h), roof=roofs[layer.name])
    out = Program(program.ground_z, tuple(new_layers[k] for k in names))
    record = []
    for layer, n in changes:
        new = new_layers[layer.name]
        record.append(LayerChange(layer.name, n, top[layer.name], new_top[layer.name],
                                  0.0 if layer.roof is None else layer.roof.rise,
                                  0.0 if new.roof is None else new.roof.rise, _roof_label(layer), _roof_label(new)))
    got = HeightRefit(out, tuple(record), len(program.layers))
    return got if got.changed else HeightRefit(program, tuple(record), len(program.layers))  # rounding alone changes nothing
