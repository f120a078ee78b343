"""Geometry-preserving program simplification.

A decoded program can stack a layer on top of an identical one (same contour, only child): the
union of the two prisms is one prism of the summed height, so the pair is one layer. Merging such
pairs changes no geometry (the compiled mesh is the same), only the program's structure, which is
what the layer count, the filter and the exporters report.
"""
from __future__ import annotations

from shapely.geometry import Polygon

from arcpro_geo.dsl import Layer, Program


def _same_outline(a, b, rel: float) -> bool:
    pa, pb = Polygon(a), Polygon(b)
    return pa.symmetric_difference(pb).area <= rel * max(pa.area, pb.area)


def merge_redundant_layers(program: Program, rel_area: float = 1e-6) -> Program:
    """Merge every only child whose outline equals its parent's (symmetric difference at most
    ``rel_area`` of the area) into its parent: heights add up, grandchildren move up a level.
    Returns the program itself when nothing merges; otherwise names are made canonical again."""
    layers = {l.name: l for l in program.layers}
    order = [l.name for l in program.layers]
    changed = True
    merged = False
    while changed:
        changed = False
        children: dict[str, list[str]] = {}
        for n in order:
            p = layers[n].parent
            if p is not None:
                children.setdefault(p, []).append(n)
        for n in order:
            kids = children.get(n, [])
            if len(kids) != 1:
                continue
            c = layers[kids[0]]
            parent = layers[n]
            if parent.pitched or not _same_outline(parent.contour, c.contour, rel_area):
                continue  # a child on a pitched roof is a dormer or a tower, never redundant
            # the merged layer keeps the child's roof (and then its contour, which the roof's edge
            # index refers to)
            contour = c.contour if c.pitched else parent.contour
            layers[n] = Layer(parent.name, parent.parent, parent.h + c.h, contour, c.roof)
            for g in children.get(c.name, []):
                gl = layers[g]
                layers[g] = Layer(gl.name, n, gl.h, gl.contour, gl.roof)
            del layers[c.name]
            order.remove(c.name)
            changed = merged = True
            break
    if not merged:
        return program
    return Program(program.ground_z, tuple(layers[n] for n in order)).canonical_names()
