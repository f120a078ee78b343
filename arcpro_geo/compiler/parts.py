"""A building's parts: groups of root layers (with their subtrees) whose prisms form one solid.

Roots that overlap or share a stretch of wall form one solid. Roots that only touch, at a corner or
along a vertical edge, do not: their union is not a 2-manifold there (an edge with four faces, a
vertex where two solids meet), and a boolean kernel joins their shells through that edge in a way
no validator accepts (val3dity 303, non-manifold). Such parts are built one by one, so that each is
a closed 2-manifold of its own and the writers can give each its own solid (BuildingParts).
"""
from __future__ import annotations

import numpy as np
from shapely.geometry import Polygon

from arcpro_geo.dsl import Program, Tolerance

from .build import program_scale
from .merge import MergedMesh, _UnionFind
from .types import Surface


def _normal2(u: np.ndarray) -> np.ndarray:
    return np.array([u[1], -u[0]])


def _edges(poly) -> np.ndarray:
    """(n, 2, 2) the edges of every ring of ``poly`` (a polygon or multipolygon)."""
    out = []
    for g in getattr(poly, "geoms", [poly]):
        for ring in (g.exterior, *g.interiors):
            xy = np.asarray(ring.coords, dtype=np.float64)
            out.append(np.stack([xy[:-1], xy[1:]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2, 2))


def shared_lines(a, b, min_length: float, eps: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Lines (point, unit direction) along which the plan outlines ``a`` and ``b`` share boundary:
    an edge of each, both ends of ``b``'s within ``eps`` of ``a``'s line, overlapping along it by
    more than ``min_length``. Found edge against edge, not by intersecting the boundaries: where a
    neighbour's corner sits on an edge to rounding (1e-11 m off it), GEOS returned only points, the
    shared wall was not cut and both solids kept it (a fold: val3dity 306)."""
    lines: list[tuple[np.ndarray, np.ndarray]] = []
    eb = _edges(b)
    for p, q in _edges(a):
        d = q - p
        length = float(np.hypot(*d))
        if length <= min_length:
            continue
        u = d / length
        normal = _normal2(u)
        near = (np.abs((eb - p) @ normal) <= eps).all(axis=1)
        if not near.any():
            continue
        t = (eb[near] - p) @ u  # (k, 2): where the near edges run along this one
        overlap = np.minimum(t.max(axis=1), length) - np.maximum(t.min(axis=1), 0.0)
        if not (overlap > min_length).any():
            continue
        if u[0] < 0 or (u[0] == 0 and u[1] < 0):
            u = -u
        if not any(abs(float(_normal2(u) @ (p - p0))) <= eps and abs(abs(float(u @ u0)) - 1) < 1e-9 for p0, u0 in lines):
            lines.append((p, u))
    return lines


def group_roots(program: Program, joined) -> list[Program]:
    """``program`` split into the programs of groups of roots (with their subtrees, statement order
    kept): roots ``a`` and ``b`` are in one group when ``joined(polygon_a, polygon_b)`` holds, or
    through a chain of such roots. One program for most buildings."""
    roots = program.roots()
    if len(roots) == 1:
        return [program]
    polys = [Polygon(r.contour) for r in roots]
    uf = _UnionFind(len(roots))
    for i in range(len(roots)):
        for j in range(i + 1, len(roots)):
            if joined(polys[i], polys[j]):
                uf.union(i, j)
    find = uf.find
    if len({find(i) for i in range(len(roots))}) == 1:
        return [program]
    root_of: dict[str, str] = {}
    for layer in program.bfs():
        root_of[layer.name] = layer.name if layer.parent is None else root_of[layer.parent]
    index = {r.name: find(i) for i, r in enumerate(roots)}
    parts: dict[int, list] = {}
    for layer in program.layers:
        parts.setdefault(index[root_of[layer.name]], []).append(layer)
    return [Program(program.ground_z, tuple(layers)) for _, layers in sorted(parts.items())]


def part_programs(program: Program, tol: Tolerance) -> list[Program]:
    """``program`` split into the programs of its parts: roots that overlap or share a stretch of
    wall are one part."""
    eps = 1e-8 * program_scale(program)

    def joined(a: Polygon, b: Polygon) -> bool:
        common = a.intersection(b)
        # a shared stretch found edge against edge too: where a corner sits on the other's edge
        # only to rounding, the intersection is a point, and the two solids were written as
        # BuildingParts sharing a wall (val3dity 601, overlapping parts)
        return common.area > tol.area or common.length > tol.length or bool(shared_lines(a, b, tol.length, eps))

    return group_roots(program, joined)


def join_parts(program: Program, parts: list[tuple[Program, MergedMesh]]) -> MergedMesh:
    """One mesh of the parts' meshes (no vertex shared between parts), layer ids of ``program``."""
    if len(parts) == 1:
        return parts[0][1]
    index = {l.name: i for i, l in enumerate(program.layers)}
    verts, faces, kinds, layers, owner, surfaces = [], [], [], [], [], []
    nv = ns = 0
    for sub, m in parts:
        to_full = np.array([index[l.name] for l in sub.layers], dtype=np.int32)
        verts.append(m.vertices)
        faces.append(m.faces + nv)
        kinds.append(m.face_kind)
        layers.append(to_full[m.face_layer])
        owner.append(m.face_surface + ns)
        surfaces += [Surface(s.kind, int(to_full[s.layer]), tuple(k + nv for k in s.exterior),
                             tuple(tuple(k + nv for k in h) for h in s.holes)) for s in m.surfaces]
        nv += len(m.vertices)
        ns += len(m.surfaces)
    return MergedMesh(np.concatenate(verts), np.concatenate(faces), np.concatenate(kinds),
                      np.concatenate(layers).astype(np.int32), np.concatenate(owner).astype(np.int32), tuple(surfaces))
