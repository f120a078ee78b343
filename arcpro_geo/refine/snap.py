"""Geometry refinement by snapping (paper §4.3).

Decoded programs come from quantised tokens, so a child that should share its parent's wall or
corner misses it by a bin or so, and the compiled mesh gets slim slivers of roof and stepped walls.
Snapping walks the tree breadth-first and moves each child vertex onto the nearest parent vertex,
or failing that the nearest point on a parent edge, when it is within ``threshold``; vertices of
siblings (and of roots, siblings on the ground) that nearly coincide are then made identical.
Parents are snapped before their children, so the chain stays consistent all the way up. A layer
whose snapped contour would break the program's rules keeps its original contour.
"""
from __future__ import annotations

import math

import numpy as np

from arcpro_geo.dsl import Layer, Program, ProgramError, Tolerance, check_contour
from shapely.geometry import Polygon

from arcpro_geo.dsl.roofcheck import roof_problem

Point2 = tuple[float, float]


def _closest_on_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[float, tuple[float, float]]:
    """Distance from ``p`` to segment ``ab`` and the closest point, exact on axis-aligned edges."""
    if a[1] == b[1]:  # horizontal edge: keep the vertex's own x, take the edge's y exactly
        x, y = float(np.clip(p[0], min(a[0], b[0]), max(a[0], b[0]))), float(a[1])
    elif a[0] == b[0]:  # vertical edge
        x, y = float(a[0]), float(np.clip(p[1], min(a[1], b[1]), max(a[1], b[1])))
    else:
        d = b - a
        t = float(np.clip(np.dot(p - a, d) / float(np.dot(d, d)), 0.0, 1.0))
        x, y = float(a[0] + t * d[0]), float(a[1] + t * d[1])
    return math.hypot(p[0] - x, p[1] - y), (x, y)


def snap_point(p: Point2, target: tuple[Point2, ...], threshold: float) -> Point2:
    """``p`` moved to the nearest vertex of the ring ``target`` within ``threshold``, else to the
    nearest point on one of its edges within ``threshold``, else unchanged."""
    t = np.asarray(target, dtype=np.float64)
    q = np.asarray(p, dtype=np.float64)
    dv = np.hypot(t[:, 0] - q[0], t[:, 1] - q[1])
    k = int(np.argmin(dv))
    if dv[k] <= threshold:
        return (float(t[k, 0]), float(t[k, 1]))
    best, point = math.inf, p
    for i in range(len(t)):
        dist, c = _closest_on_segment(q, t[i], t[(i + 1) % len(t)])
        if dist < best:
            best, point = dist, c
    return point if best <= threshold else p


def _dedupe(contour: list[Point2]) -> tuple[Point2, ...]:
    """Drop vertices equal to their predecessor (two vertices snapped onto the same corner)."""
    return _dedupe_map(contour)[0]


def _dedupe_map(contour: list[Point2]) -> tuple[tuple[Point2, ...], list[int]]:
    """:func:`_dedupe` and, per input vertex, the index of the output vertex it became."""
    out: list[Point2] = []
    where: list[int] = []
    for p in contour:
        if not out or p != out[-1]:
            out.append(p)
        where.append(len(out) - 1)
    while len(out) > 1 and out[0] == out[-1]:
        out.pop()
        where = [0 if w == len(out) else w for w in where]
    return tuple(out), where


def _moved_roof(roof, where: list[int], n_out: int):
    """The roof of a layer whose vertices were merged: its edge k becomes the edge starting at the
    vertex that k's start vertex became (the same wall, if it survived)."""
    if roof is None or not roof.pitched or roof.type in ("hip", "pyramid"):
        return roof
    from arcpro_geo.dsl.program import Roof

    k = roof.edge if 0 <= roof.edge < len(where) else 0
    return Roof(roof.type, roof.rise, where[k] % max(n_out, 1))


def _valid(contour, parent: tuple[Point2, ...] | None, tol: Tolerance) -> bool:
    try:
        poly = check_contour(contour, tol)
    except ProgramError:
        return False
    return parent is None or Polygon(parent).buffer(tol.length, join_style="mitre").covers(poly)


def snap_program(program: Program, threshold: float, tol: Tolerance | None = None,
                 sibling_edges: bool = False) -> Program:
    """The program with each child's vertices snapped to its parent's vertices or edges within
    ``threshold`` (world units), recursively from the roots, and near-coincident sibling vertices
    merged. With ``sibling_edges`` a vertex near an earlier sibling's edge (roots included) moves
    onto it too, so that nearly coincident walls of siblings coincide. Statement order and names
    are kept; heights are unchanged; roofs follow their contour (the edge index moves with its
    wall)."""
    if threshold <= 0:
        return program
    if tol is None:
        pts = [p for layer in program.layers for p in layer.contour]
        span = max(max(p[0] for p in pts) - min(p[0] for p in pts), max(p[1] for p in pts) - min(p[1] for p in pts))
        tol = Tolerance.for_scale(span)
    snapped: dict[str, tuple[Point2, ...]] = {}
    roofs = {}
    siblings_done: dict[str | None, list[tuple[Point2, ...]]] = {}
    for layer in program.bfs():
        parent = None if layer.parent is None else snapped[layer.parent]
        contour = [tuple(map(float, p)) for p in layer.contour]
        if parent is not None:
            contour = [snap_point(p, parent, threshold) for p in contour]
        earlier = [p for ring in siblings_done.get(layer.parent, []) for p in ring]
        if earlier:
            contour = [_snap_vertex_only(p, earlier, threshold, parent) for p in contour]
        if sibling_edges and earlier:
            rings = siblings_done[layer.parent]
            contour = [p if p in earlier or (parent is not None and p in parent) else
                       min((snap_point(p, r, threshold) for r in rings), key=lambda q: math.dist(p, q))
                       for p in contour]
        candidate, where = _dedupe_map(contour)
        ok = _valid(candidate, parent, tol)
        roof = _moved_roof(layer.roof, where, len(candidate)) if ok else layer.roof
        if ok and layer.pitched and roof_problem(candidate, roof):
            ok, roof = False, layer.roof  # e.g. snapping made a hip's contour non-convex
        snapped[layer.name] = candidate if ok else tuple(layer.contour)
        roofs[layer.name] = roof
        siblings_done.setdefault(layer.parent, []).append(snapped[layer.name])
    layers = tuple(Layer(l.name, l.parent, l.h, snapped[l.name], roofs[l.name]) for l in program.layers)
    return Program(program.ground_z, layers)


def _snap_vertex_only(p: Point2, candidates: list[Point2], threshold: float, parent) -> Point2:
    """``p`` moved onto the nearest earlier sibling vertex within ``threshold``; a vertex already
    sitting on a parent vertex stays (the parent's geometry wins)."""
    if parent is not None and p in parent:
        return p
    c = np.asarray(candidates, dtype=np.float64)
    d = np.hypot(c[:, 0] - p[0], c[:, 1] - p[1])
    k = int(np.argmin(d))
    return (float(c[k, 0]), float(c[k, 1])) if 0 < d[k] <= threshold else p
