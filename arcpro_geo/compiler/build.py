"""Prisms and their boolean union: program -> raw triangle mesh with per-triangle layer ids.

The union runs in a local frame (the program's xy centre and ground z subtracted) so that the
boolean kernel works on small numbers; the result is mapped back to float64 world coordinates and
every vertex that lies (within a tiny tolerance) on a candidate coordinate of the program, a
contour vertex in xy or a layer's bottom/top in z, is replaced by that exact value. Vertices that
are true intersections (crossing walls of overlapping siblings) keep the computed coordinates.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from arcpro_geo.dsl import Program

from .clean import drop_flat_shells, remove_degenerate
from .errors import CompileError
from .roofs import layer_solid

MANIFOLD_TOL = 0.0  # exact booleans: sliver handling is ours (clean.py, merge.py)


@dataclass(frozen=True)
class RawMesh:
    """The union as manifold3d returns it, in world coordinates, one layer id per triangle."""

    vertices: np.ndarray  # (V, 3) float64 world
    faces: np.ndarray  # (F, 3) int64, outward (counter-clockwise seen from outside)
    tri_layer: np.ndarray  # (F,) int32 index into program.layers of the prism it came from
    scale_m: float  # horizontal/vertical extent of the program, for relative tolerances


def program_scale(program: Program) -> float:
    """The largest extent of the program's bounding box (world units), at least 1e-9."""
    pts = np.array([p for layer in program.layers for p in layer.contour], dtype=np.float64)
    span = float(np.ptp(pts, axis=0).max()) if len(pts) else 0.0
    base = program.base_z()
    top = max((base[l.name] + l.h + (l.roof.rise if l.pitched else 0.0) - program.ground_z for l in program.layers), default=0.0)
    return max(span, program.max_height, top, 1e-9)


def _frame(program: Program) -> np.ndarray:
    pts = np.array([p for layer in program.layers for p in layer.contour], dtype=np.float64)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = 0.5 * (lo + hi)
    return np.array([centre[0], centre[1], program.ground_z], dtype=np.float64)


def _local_base(program: Program) -> dict[str, float]:
    """Layer name -> bottom z in the local frame (ground 0), summed down the tree.

    Computing local levels as ``world - ground`` would round differently for a parent's top and
    its child's bottom (48.91 - 45.59 != 3.32 in float64), leaving a 4e-15 m gap that the union
    keeps as two faces; sums of heights are the same number for both.
    """
    base: dict[str, float] = {}
    by_name = {layer.name: layer for layer in program.layers}
    for layer in program.bfs():
        base[layer.name] = 0.0 if layer.parent is None else base[layer.parent] + float(by_name[layer.parent].h)
    return base


def _prism(m3d, ring: np.ndarray, z0: float, z1: float):
    """A closed prism over the counter-clockwise ``ring`` from ``z0`` to ``z1`` as a Manifold.

    Built directly as a float64 mesh rather than through ``CrossSection.extrude``: the 2D kernel
    (Clipper2) rounds coordinates to a 1e-8 grid, which turns a child vertex lying on its parent's
    edge into a micro-sliver; exact inputs let the boolean see shared walls as coincident.
    """
    import mapbox_earcut

    n = len(ring)
    verts = np.concatenate([np.column_stack([ring, np.full(n, z0)]), np.column_stack([ring, np.full(n, z1)])])
    cap = np.asarray(mapbox_earcut.triangulate_float64(ring, np.array([n], dtype=np.uint32)), dtype=np.int64).reshape(-1, 3)
    k = np.arange(n)
    k1 = (k + 1) % n
    walls = np.concatenate([np.stack([k, k1, k1 + n], axis=1), np.stack([k, k1 + n, k + n], axis=1)])
    tris = np.concatenate([cap[:, ::-1], cap + n, walls]).astype(np.uint64)
    return m3d.Manifold(m3d.Mesh64(vert_properties=np.ascontiguousarray(verts), tri_verts=np.ascontiguousarray(tris), tolerance=MANIFOLD_TOL))


def _roofed(m3d, ring: np.ndarray, z0: float, h: float, roof):
    """The layer's prism with its pitched roof, built exactly (:mod:`.roofs`), as a Manifold."""
    verts, tris, _ = layer_solid(ring, z0, h, roof)
    if not _closed(tris):
        raise CompileError("roof_failed", f"the {roof.type} roof solid is not closed")
    return m3d.Manifold(m3d.Mesh64(vert_properties=np.ascontiguousarray(verts),
                                   tri_verts=np.ascontiguousarray(tris.astype(np.uint64)), tolerance=MANIFOLD_TOL))


def union_prisms(program: Program) -> RawMesh:
    """Extrude every layer, union them with manifold3d and label triangles by source prism."""
    import manifold3d as m3d

    origin = _frame(program)
    base = _local_base(program)
    solids, id_to_layer = [], {}
    for i, layer in enumerate(program.layers):
        local = np.asarray(layer.contour, dtype=np.float64) - origin[:2]
        if layer.pitched:
            solid = _roofed(m3d, local, base[layer.name], float(layer.h), layer.roof)
        else:
            solid = _prism(m3d, local, base[layer.name], base[layer.name] + float(layer.h))
        if solid.status() != m3d.Error.NoError or solid.is_empty():
            raise CompileError("boolean_failed", f"the prism of {layer.name} is not a valid solid ({solid.status()})")
        solid = solid.as_original()
        id_to_layer[solid.original_id()] = i
        solids.append(solid)
    union = solids[0] if len(solids) == 1 else m3d.Manifold.batch_boolean(solids, m3d.OpType.Add)
    if union.status() != m3d.Error.NoError:
        raise CompileError("boolean_failed", f"manifold3d union failed with status {union.status()}")
    if union.is_empty() or union.num_tri() == 0:
        raise CompileError("empty", "the union of the layer prisms is empty")
    mesh = union.to_mesh64() if hasattr(union, "to_mesh64") else union.to_mesh()
    local_v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64).reshape(-1, 3)
    tri_layer = np.full(len(faces), -1, dtype=np.int32)
    run_index = np.asarray(mesh.run_index, dtype=np.int64) // 3
    for r, oid in enumerate(np.asarray(mesh.run_original_id).tolist()):
        if oid not in id_to_layer:
            raise CompileError("boolean_failed", f"triangle run {r} has an unknown source id {oid}")
        tri_layer[run_index[r]:run_index[r + 1]] = id_to_layer[oid]
    if (tri_layer < 0).any():
        raise CompileError("boolean_failed", "some triangles have no source prism")
    scale = program_scale(program)
    vertices = _snap_to_candidates(program, local_v, origin, tol=1e-8 * scale)
    try:
        cleaned = remove_degenerate(vertices, faces, tri_layer, eps=1e-8 * scale)
    except CompileError:
        cleaned = None
    if cleaned is not None and _closed(cleaned[0]):
        faces, tri_layer = cleaned  # otherwise keep the union's slivers: closed, merely not minimal
    faces, tri_layer = drop_flat_shells(vertices, faces, tri_layer, eps=1e-9 * scale**3)
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return RawMesh(vertices[used], remap[faces], tri_layer, scale)


def _closed(faces: np.ndarray) -> bool:
    """Every directed edge used once and matched by its reverse (closed, consistently wound)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    fwd = np.unique(e, axis=0)
    if len(fwd) != len(e):
        return False
    rev = np.unique(e[:, ::-1], axis=0)
    return bool(np.array_equal(fwd, rev))


def _snap_to_candidates(program: Program, local_v: np.ndarray, origin: np.ndarray, tol: float) -> np.ndarray:
    """World coordinates of ``local_v``, exact where a vertex sits on a program coordinate."""
    world = local_v + origin
    cand_xy = np.unique(np.array([p for layer in program.layers for p in layer.contour], dtype=np.float64), axis=0)
    dist, idx = cKDTree(cand_xy - origin[:2]).query(local_v[:, :2])
    hit = dist <= tol
    world[hit, :2] = cand_xy[idx[hit]]
    local_base, world_base = _local_base(program), program.base_z()
    pairs = {}
    for layer in program.layers:  # local level -> exact world level, bottoms and tops
        pairs.setdefault(local_base[layer.name], world_base[layer.name])
        pairs.setdefault(local_base[layer.name] + float(layer.h), world_base[layer.name] + layer.h)
        if layer.pitched:
            pairs.setdefault(local_base[layer.name] + float(layer.h) + float(layer.roof.rise),
                             world_base[layer.name] + layer.h + layer.roof.rise)
    local_levels = np.array(list(pairs.keys()), dtype=np.float64)
    world_levels = np.array(list(pairs.values()), dtype=np.float64)
    dz = np.abs(local_v[:, 2:3] - local_levels[None, :])
    k = dz.argmin(axis=1)
    zhit = dz[np.arange(len(k)), k] <= tol
    world[zhit, 2] = world_levels[k[zhit]]
    return world
