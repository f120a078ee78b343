"""Programs from a footprint's OpenStreetMap tags, for the buildings the cloud does not show.

A footprint from an OSM file carries what mappers know of the building (``tiling/osm.py``):
``height``, ``building:levels``, ``roof:shape``, ``roof:height``, ``roof:levels``,
``roof:angle``, ``roof:orientation``, ``roof:direction``. Where the cloud has no point of a
building (built after the scan, hidden, misclassified) or too few (``min_points``), these tags
make a program the way the Simple 3D Buildings scheme reads them, instead of leaving the building
out of the city:

* the total height is ``height``; without it ``building:levels`` x :data:`LEVEL_M` plus the
  roof's height (levels exclude the roof's levels in OSM); without either there is no model;
* the roof's height is ``roof:height``; else ``roof:levels`` x :data:`LEVEL_M`; else the
  ``roof:angle`` (or :data:`DEFAULT_PITCH_DEG`) over the roof's run (half the width across a
  gable's ridge, the whole depth of a shed, the inradius of a hip): the eaves lie that far below
  the total height, never lower than :data:`MIN_EAVE_M`;
* ``roof:shape`` maps onto the DSL's primitives (:data:`SHAPES`; shapes it has none for are flat
  and say so); a gable's ridge runs along the outline's longest main axis (``roof:orientation=
  across``: the other one); a shed's low eave faces ``roof:direction`` (the bearing the roof slopes
  down towards, taken in the map grid), else it lies on the longest edge; hip and pyramid need a
  convex outline and are a gable otherwise;
* ``min_height`` (a part that starts above the ground: a passage, an overhang) cannot be said in
  the DSL, whose layers stand on the ground or on a parent: the part is modelled from the ground,
  and the description says so.

Measured points always win over tags: only buildings the tiling stage left without (enough)
points are modelled from them (``degraded``, with the tiling stage's reason and ``source``
``osm_tags``).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np

from arcpro_geo.dsl import Layer, Program, ProgramError, Roof, Tolerance, check_program, program_to_json
from arcpro_geo.dsl.grammar import MAX_RISE_RATIO
from arcpro_geo.dsl.roofcheck import extent, is_convex
from arcpro_geo.dsl.roofgeom import roof_run
from arcpro_geo.refine.outline import simplify_outline
from arcpro_geo.refine.roof_fit import orienting_edges

from .results import BuildingResult

#: Storey height (m) for ``building:levels`` and ``roof:levels`` (the usual OSM 3D renderers' value).
LEVEL_M = 3.0
#: Pitch (degrees) of a pitched roof whose tags give neither its height nor its angle.
DEFAULT_PITCH_DEG = 35.0
#: The eaves stay at least this high (m); a roof that would leave less is lowered to fit.
MIN_EAVE_M = 1.0
#: A roof lower than this (m) is flat.
MIN_RISE_M = 0.3

#: ``roof:shape`` values -> the DSL's roof type ("flat" for the flat ones and those it has no
#: primitive for; the latter are named in the description).
SHAPES = {
    "flat": "flat", "gabled": "gable", "saltbox": "gable", "gambrel": "gable", "round": "gable",
    "skillion": "shed", "lean_to": "shed", "hipped": "hip", "half-hipped": "hip", "side_hipped": "hip",
    "mansard": "hip", "pyramidal": "pyramid", "cone": "pyramid", "dome": "pyramid", "onion": "pyramid",
}


def _num(attrs: Mapping[str, Any], key: str) -> float | None:
    v = attrs.get(key)
    if v is None or isinstance(v, bool):
        return None
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) and v >= 0 else None


def has_height(attrs: Mapping[str, Any] | None) -> bool:
    """Whether the tags say how tall the building is (``height`` or ``building:levels``)."""
    return bool(attrs) and ((_num(attrs, "osm_height_m") or 0) > 0 or (_num(attrs, "osm_levels") or 0) > 0)


def _bearing_edge(c: np.ndarray, bearing_deg: float) -> int:
    """The edge whose outward normal points nearest to ``bearing_deg`` (clockwise from grid north)."""
    d = np.roll(c, -1, axis=0) - c
    normals = np.column_stack([d[:, 1], -d[:, 0]])  # outward for a counter-clockwise ring
    b = math.radians(bearing_deg)
    want = np.array([math.sin(b), math.cos(b)])
    length = np.linalg.norm(normals, axis=1)
    cos = normals @ want / np.maximum(length, 1e-12)
    best = np.flatnonzero(cos >= cos.max() - 1e-9)
    return int(best[np.argmax(length[best])])


def _gable_edge(c: np.ndarray, across: bool) -> int:
    """A main-axis edge: the longest one (the ridge along it), or with ``across`` the longest one
    perpendicular to it."""
    d = np.roll(c, -1, axis=0) - c
    length = np.linalg.norm(d, axis=1)
    cands = orienting_edges(c) or list(range(len(c)))
    along = max(cands, key=lambda k: length[k])
    if not across:
        return along
    u = d[along] / length[along]
    perp = [k for k in cands if abs(float(d[k] @ u)) / length[k] < 0.5]
    return max(perp, key=lambda k: length[k]) if perp else along


def tags_program(footprint_local, attrs: Mapping[str, Any]) -> tuple[Program | None, str]:
    """(program in the footprint's local frame, ground at z = 0; how the tags were read), or
    (None, why not) when the tags give no height or no valid program follows from them."""
    attrs = attrs or {}
    outline = simplify_outline(footprint_local)
    if outline is None:
        return None, "the footprint has no usable outline"
    c = np.asarray(outline, dtype=np.float64)
    height, levels = _num(attrs, "osm_height_m"), _num(attrs, "osm_levels")
    if not height and not levels:
        return None, "its tags give no height (height or building:levels)"
    said = []
    raw_shape = attrs.get("osm_roof_shape")
    shape = str(raw_shape).strip().lower() if raw_shape else "flat"
    kind = SHAPES.get(shape)
    if kind is None:
        kind = "flat"
        said.append(f"roof:shape={raw_shape} has no primitive: flat")
    if kind in ("hip", "pyramid") and not is_convex(outline):
        said.append(f"roof:shape={shape} on a non-convex outline: gable")
        kind = "gable"
    edge = 0
    if kind == "gable":
        edge = _gable_edge(c, str(attrs.get("osm_roof_orientation") or "").strip().lower() == "across")
    elif kind == "shed":
        direction = _num(attrs, "osm_roof_direction_deg")
        if direction is not None:
            edge = _bearing_edge(c, direction)
        else:
            d = np.roll(c, -1, axis=0) - c
            edge = int(np.argmax(np.linalg.norm(d, axis=1)))
    rise, rise_from = 0.0, None
    if kind != "flat":
        run = roof_run(c, kind, edge)
        if _num(attrs, "osm_roof_height_m") is not None:
            rise, rise_from = _num(attrs, "osm_roof_height_m"), "roof:height"
        elif _num(attrs, "osm_roof_levels"):
            rise, rise_from = _num(attrs, "osm_roof_levels") * LEVEL_M, "roof:levels"
        elif _num(attrs, "osm_roof_angle_deg"):
            angle = _num(attrs, "osm_roof_angle_deg")
            rise, rise_from = math.tan(math.radians(angle)) * run, f"roof:angle {angle:g} deg"
        else:
            rise, rise_from = math.tan(math.radians(DEFAULT_PITCH_DEG)) * run, f"{DEFAULT_PITCH_DEG:g} deg pitch"
        rise = min(rise, MAX_RISE_RATIO * extent(outline))
    if height:
        total, total_from = height, f"height {height:g} m"
    else:
        total, total_from = levels * LEVEL_M + rise, f"{levels:g} levels x {LEVEL_M:g} m"
    if kind != "flat" and total - rise < MIN_EAVE_M:
        rise = total - MIN_EAVE_M
        said.append(f"roof lowered to keep the eaves {MIN_EAVE_M:g} m up")
    if kind != "flat" and rise < MIN_RISE_M:
        said.append(f"roof:shape={shape} too low to pitch: flat")
        kind, rise, edge = "flat", 0.0, 0
    eave = total - rise
    if eave < MIN_EAVE_M:
        return None, f"its tags give a height of {total:g} m, below {MIN_EAVE_M:g} m"
    roof = None if kind == "flat" else Roof(kind, float(rise), int(edge))
    what = f"{total_from}" + ("" if kind == "flat" else f", {kind} roof {rise:.2f} m high ({rise_from})")
    mh = _num(attrs, "osm_min_height_m")
    if mh:
        said.append(f"min_height {mh:g} m not modelled: the part stands on the ground")
    program = Program(0.0, (Layer("L1", None, float(eave), tuple(map(tuple, outline)), roof),))
    try:
        check_program(program, tol=Tolerance.for_scale(extent(outline)))
    except ProgramError as e:
        return None, f"the program from its tags is not valid ({e})"
    return program, "; ".join([what] + said)


def tags_result(skipped, footprint, ground_z: float):
    """A building the tiling stage skipped (``skipped``, no or too few points), modelled from its
    footprint's OSM tags where they give a height: ``degraded`` with the skip's reason and
    ``source`` ``osm_tags``; otherwise ``skipped`` itself, its message saying why the tags did not
    serve where the footprint has some."""
    import shapely.affinity

    from arcpro_geo.compiler import CompileError, compile_program  # manifold3d: not at the run's start-up

    attrs = footprint.attributes or {}

    def said(why: str):
        return dataclasses.replace(skipped, message=f"{skipped.message}; not modelled from its OSM tags: {why}")

    if not has_height(attrs):  # a roof tag without a height is worth a word; no 3D tag at all is not
        roofed = any(attrs.get(k) is not None for k in attrs if k.startswith(("osm_roof", "osm_min_height")))
        return said("they give no height (height or building:levels)") if roofed else skipped

    if not math.isfinite(ground_z):
        return said("no ground height is known (no point around the footprint)")
    ox, oy = footprint.anchor_xy
    program, how = tags_program(shapely.affinity.translate(footprint.polygon, -ox, -oy), attrs)
    if program is None:
        return said(how)
    world = program.affine(1.0, ox, oy, float(ground_z))
    try:
        model = compile_program(world, footprint.id)
    except CompileError as e:
        return said(f"its program does not compile ({e})")
    return BuildingResult(id=skipped.id, status="degraded", reason=skipped.reason, stage=skipped.stage,
                          message=f"{skipped.message}; modelled from its OSM tags: {how}",
                          program=program_to_json(world), tile=skipped.tile, n_points=skipped.n_points,
                          source="osm_tags", model=model)
