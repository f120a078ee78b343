"""Buildings the cloud does not show, modelled from the buildings beside them.

A sparse scan (0.3 points/m2 and less) leaves small buildings without a single point: a shed in a
garden, the narrow middle house of a terrace. Their footprint is known, and their neighbours'
heights are the best evidence there is (a terrace's houses share their eaves; a courtyard's
buildings their storeys). Such a building gets its footprint extruded to the median height of the
modelled buildings whose footprints lie within ``neighbour_m`` of its own (at least one), on the
ground the tiling estimated around it (or the neighbours' median ground where it found none).
The verdict stays ``degraded``, with the skip's reason and ``source`` ``neighbours``, so a user can
tell such a guess from a measured model and filter it out.

Only where the cloud is too sparse to have seen the building: at the neighbours' density of
building points (their points over their footprints' area), its own footprint should hold fewer
than ``MAX_EXPECTED_POINTS``. A footprint that should hold more and holds none is most likely not
built (demolished, under construction, a register ahead of the ground) and stays ``skipped``,
its message saying how many points were expected.

A neighbour's height is the mean height of its tallest part's roof above its ground: the eaves
plus the roof's rise times the mean of its unit shape (1/2 for sheds and gables, 1/3 for hips and
pyramids), close to the 70th percentile of the points of such a roof that the footprint LOD1
extrusion takes.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from arcpro_geo.dsl import Layer, Program, program_from_json, program_to_json

#: A footprint expected to hold this many points or more (at its neighbours' density) and holding
#: none is taken for not built, not for missed: a scan that would put 5 points on it on average
#: misses it with a chance of e^-5 (0.7 %); at 3 (5 %) a 10 m2 Delft house thinned to 0.3 points/m2
#: was left out.
MAX_EXPECTED_POINTS = 5.0
#: Mean of each roof type's unit shape over its contour (a rectangle's: exact for sheds and gables).
ROOF_MEAN = {"flat": 0.0, "shed": 0.5, "gable": 0.5, "hip": 1.0 / 3.0, "pyramid": 1.0 / 3.0}


def roof_height(program: dict) -> float | None:
    """Above its ground, the mean roof height of the tallest part of a program (JSON form)."""
    p = program_from_json(program)
    base = p.base_z()
    tops = [base[l.name] + l.h + (0.0 if l.roof is None else l.roof.rise * ROOF_MEAN.get(l.roof.type, 0.5))
            - p.ground_z for l in p.layers]
    return max(tops) if tops else None


def neighbour_ids(footprints, wanted: list[str], distance_m: float) -> dict[str, list[str]]:
    """For each id in ``wanted``, the ids of the other footprints within ``distance_m`` of it."""
    import shapely

    polys = [f.polygon for f in footprints]
    ids = [f.id for f in footprints]
    tree = shapely.STRtree(polys)
    at = {f.id: k for k, f in enumerate(footprints)}
    out: dict[str, list[str]] = {}
    for fid in wanted:
        k = at[fid]
        near = tree.query(polys[k], predicate="dwithin", distance=distance_m)
        out[fid] = [ids[j] for j in sorted(int(j) for j in near) if j != k]
    return out


def neighbours_result(skipped, footprint, ground_z: float, neighbours: list[tuple[float, float | None, int, float]]):
    """``skipped`` (a building with no or too few points) modelled from ``neighbours`` ((ground z,
    roof height, points, footprint area) of each modelled neighbour): ``degraded``, ``source``
    ``neighbours``; or ``skipped`` itself, its message saying why not, where it cannot be."""
    import shapely.affinity

    from arcpro_geo.compiler import CompileError, compile_program  # manifold3d: not at the run's start-up
    from arcpro_geo.refine.outline import simplify_outline

    def said(why: str):
        return dataclasses.replace(skipped, message=f"{skipped.message}; not modelled from its neighbours: {why}")

    neighbours = [n for n in neighbours if n[1] is not None and math.isfinite(n[1]) and n[1] > 0]
    if not neighbours:
        return skipped
    heights = [h for _, h, _, _ in neighbours]
    area = sum(a for _, _, _, a in neighbours)
    density = sum(n for _, _, n, _ in neighbours) / area if area > 0 else 0.0
    expected = density * footprint.polygon.area
    if expected >= MAX_EXPECTED_POINTS:
        return said(f"at their density ({density:.2f} points/m2) its footprint should hold about {expected:.0f} "
                    "points: not built, or not yet?")
    h = float(np.median(heights))
    ground = float(ground_z) if math.isfinite(ground_z) else float(np.median([g for g, _ in neighbours]))
    ox, oy = footprint.anchor_xy
    outline = simplify_outline(shapely.affinity.translate(footprint.polygon, -ox, -oy))
    if outline is None:
        return said("its footprint has no usable outline")
    world = Program(0.0, (Layer("L1", None, h, outline),)).affine(1.0, ox, oy, ground)
    try:
        model = compile_program(world, footprint.id, exportable=True)
    except (CompileError, ValueError) as e:
        return said(f"its program does not compile ({e})")
    n = len(heights)
    return dataclasses.replace(
        skipped, status="degraded", source="neighbours", program=program_to_json(world), model=model,
        message=f"{skipped.message}; modelled from its {n} neighbour{'s' if n != 1 else ''}: the footprint extruded "
                f"to their median roof height, {h:.2f} m")
