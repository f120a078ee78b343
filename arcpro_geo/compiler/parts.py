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

from .merge import MergedMesh, _UnionFind
from .types import Surface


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
    def joined(a: Polygon, b: Polygon) -> bool:
        common = a.intersection(b)
        return common.area > tol.area or common.length > tol.length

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
