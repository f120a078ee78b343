"""What the GIS context knows and the model does not: the ground height and the footprint.

- Ground prior: the tiling stage estimates each building's ground from nearby ground-class points,
  a better figure than a model that sees only roof and wall points. ``apply_ground_prior`` sets the
  program's ground to it and changes the root heights so the tops stay where the model put them.
- Footprint prior: the registered footprint is the outline the building stands on. Where the
  predicted root contour agrees with it (IoU >= ``iou``), the root contour is replaced by the
  simplified footprint; otherwise root vertices within ``snap_m`` of the footprint are snapped onto
  its vertices or edges. Children are then clipped to their (new) parent and snapped to it. A
  result that breaks the program's rules is discarded and the prediction kept.
- LOD1 fallback: the footprint extruded to a roof-height percentile, as one layer (what 3dfier
  does), for buildings whose prediction cannot be used.

All functions work in the building's local frame (metres relative to the tile origin).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from arcpro_geo.dsl import Layer, Program, ProgramError, Tolerance, check_program
from arcpro_geo.dsl.repair import repair_roof
from arcpro_geo.refine.heights import MIN_LAYER_H_M  # the least a layer stands above its parent (m): one rule
from arcpro_geo.refine.outline import simplify_outline
from arcpro_geo.refine.snap import snap_point, snap_program

MIN_PART_AREA_FRAC = 0.02


@dataclass(frozen=True)
class PriorOutcome:
    program: Program
    action: str  # "replaced", "snapped", "unchanged", "rejected"


def apply_ground_prior(program: Program, ground_z: float) -> Program:
    """Ground set to ``ground_z``, root heights changed so that every top stays put; a root whose
    top would end below the new ground keeps a minimal height above it."""
    dz = program.ground_z - ground_z
    layers = tuple(Layer(l.name, l.parent, max(l.h + dz, MIN_LAYER_H_M) if l.parent is None else l.h, l.contour, l.roof)
                   for l in program.layers)
    return Program(float(ground_z), layers)


def _tol(program: Program) -> Tolerance:
    pts = np.array([p for l in program.layers for p in l.contour], dtype=np.float64)
    return Tolerance.for_scale(float(np.ptp(pts, axis=0).max()) if len(pts) else 1.0)


def _ring(geom) -> tuple[tuple[float, float], ...] | None:
    return simplify_outline(geom)


def _clip_children(program: Program, roots: dict[str, tuple]) -> Program | None:
    """Children clipped to their parent's (possibly new) contour, breadth-first; a child that
    loses (almost) everything is dropped with its subtree."""
    contours = dict(roots)
    dropped: set[str] = set()
    out = []
    for layer in program.bfs():
        if layer.parent is None:
            out.append(Layer(layer.name, None, layer.h, contours[layer.name], repair_roof(layer, contours[layer.name])))
            continue
        if layer.parent in dropped:
            dropped.add(layer.name)
            continue
        parent = Polygon(contours[layer.parent])
        child = Polygon(layer.contour)
        if not child.is_valid:
            child = shapely.make_valid(child)
        clipped = child.intersection(parent)
        if clipped.area < MIN_PART_AREA_FRAC * max(child.area, 1e-9):
            dropped.add(layer.name)
            continue
        ring = layer.contour if parent.buffer(1e-9).covers(child) else _ring(clipped)
        if ring is None:
            dropped.add(layer.name)
            continue
        contours[layer.name] = ring
        out.append(Layer(layer.name, layer.parent, layer.h, ring, repair_roof(layer, ring)))
    names = [l.name for l in program.layers if l.name not in dropped]
    by_name = {l.name: l for l in out}
    return Program(program.ground_z, tuple(by_name[n] for n in names)) if names else None


def apply_footprint_prior(program: Program, footprint, iou_min: float, snap_m: float) -> PriorOutcome:
    """See the module docstring; ``footprint`` is a shapely polygon in the program's frame."""
    outline = simplify_outline(footprint)
    if outline is None:
        return PriorOutcome(program, "unchanged")
    fp = Polygon(outline)
    roots = [l for l in program.layers if l.parent is None]
    union = shapely.union_all([Polygon(l.contour) for l in roots])
    iou = union.intersection(fp).area / max(union.union(fp).area, 1e-9)
    if len(roots) == 1 and iou >= iou_min:
        new_roots, action = {roots[0].name: outline}, "replaced"
    elif snap_m > 0:
        new_roots = {}
        for r in roots:
            snapped = tuple(snap_point(tuple(p), outline, snap_m) for p in r.contour)
            clipped = Polygon(snapped).intersection(fp) if Polygon(snapped).is_valid else None
            ring = _ring(clipped) if clipped is not None and clipped.area > 0 else None
            new_roots[r.name] = ring or r.contour
        action = "snapped"
    else:
        return PriorOutcome(program, "unchanged")
    candidate = _clip_children(program, new_roots)
    if candidate is None:
        return PriorOutcome(program, "rejected")
    try:
        tol = _tol(candidate)
        candidate = snap_program(candidate, snap_m, tol) if snap_m > 0 else candidate
        check_program(candidate, tol=tol)
    except ProgramError:
        return PriorOutcome(program, "rejected")
    return PriorOutcome(candidate, action)


def lod1_program(footprint, points_local: np.ndarray, percentile: float) -> Program | None:
    """One layer: the simplified footprint extruded from the local ground (z = 0) to the
    ``percentile`` of the building points' heights; None without a usable outline or height."""
    outline = simplify_outline(footprint)
    if outline is None or len(points_local) == 0:
        return None
    h = float(np.percentile(points_local[:, 2], percentile))
    if not np.isfinite(h) or h < MIN_LAYER_H_M:
        h = max(float(points_local[:, 2].max()), MIN_LAYER_H_M) if np.isfinite(points_local[:, 2].max()) else None
    if h is None:
        return None
    p = Program(0.0, (Layer("L1", None, h, outline),))
    try:
        check_program(p, tol=_tol(p))
    except ProgramError:
        return None
    return p


#: The footprint fill: the share of the footprint's area the roots must leave uncovered before the
#: uncovered part is added, the least area (m2) and width (m) of a piece, and the points it needs.
FILL_MIN_SHARE = 0.1
FILL_MIN_AREA_M2 = 2.0
FILL_MIN_WIDTH_M = 1.0
FILL_MIN_POINTS = 3


def fill_footprint(program: Program, footprint, points_local: np.ndarray) -> Program | None:
    """``program`` with the part of the footprint its roots leave uncovered added as root layers,
    or None where there is nothing to add (or the result breaks the program's rules).

    The footprint is where the building stands; a decoded program whose roots cover only part of
    it (on Delft thinned to 0.3 points/m2, programs whose roots cover a quarter of the footprint
    lost metres to the footprint LOD1) leaves the building's other points to walls metres away. The
    uncovered part (where it is at least ``FILL_MIN_SHARE`` of the footprint) is split into its
    pieces; a piece of at least ``FILL_MIN_AREA_M2`` and ``FILL_MIN_WIDTH_M`` wide, without holes,
    holding at least ``FILL_MIN_POINTS`` building points becomes a flat root at the LOD1 rule's
    height of its own points (the 70th percentile; the height refit then fits it). Its edges are
    the roots' own where they meet, so the compiler joins them along those walls."""
    outline = simplify_outline(footprint)
    if outline is None or not program.layers:
        return None
    fp = Polygon(outline)
    roots = [l for l in program.layers if l.parent is None]
    covered = shapely.union_all([Polygon(l.contour) for l in roots])
    rest = fp.difference(covered)
    if rest.is_empty or rest.area < FILL_MIN_SHARE * fp.area:
        return None
    pieces = [g for g in getattr(rest, "geoms", [rest]) if isinstance(g, Polygon)]
    names = {l.name for l in program.layers}
    added = []
    pts = np.asarray(points_local, dtype=np.float64)
    for piece in sorted(pieces, key=lambda g: -g.area):
        if piece.area < FILL_MIN_AREA_M2 or piece.interiors or piece.buffer(-FILL_MIN_WIDTH_M / 2).is_empty:
            continue
        inside = shapely.contains_xy(piece, pts[:, 0], pts[:, 1]) if len(pts) else np.zeros(0, dtype=bool)
        if inside.sum() < FILL_MIN_POINTS:
            continue
        ring = orient(piece.simplify(0.0), sign=1.0).exterior.coords[:-1]
        if len(ring) < 3:
            continue
        h = float(np.percentile(pts[inside, 2], 70.0))
        if not np.isfinite(h) or h < MIN_LAYER_H_M:
            continue
        k = len(names) + 1
        while f"L{k}" in names:
            k += 1
        names.add(f"L{k}")  # the added layers' names are taken too
        added.append(Layer(f"L{k}", None, h, tuple((float(x), float(y)) for x, y in ring)))
    if not added:
        return None
    n_roots = next((k for k, l in enumerate(program.layers) if l.parent is not None), len(program.layers))
    filled = Program(program.ground_z, program.layers[:n_roots] + tuple(added) + program.layers[n_roots:])
    try:
        check_program(filled, tol=_tol(filled))
    except ProgramError:
        return None
    return filled
