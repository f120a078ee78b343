"""Post-conditions every compiled building must meet (checked on every compile).

The expected volume is computed independently of the boolean kernel: the program is cut into
horizontal slabs between consecutive layer levels, and each slab's cross-section is the shapely
union of the contours of the layers spanning it. Where no layers overlap this is exactly the sum of
``area * h``; where siblings or roots overlap it is the true union volume (between the largest
layer volume and the sum).
"""
from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon

from arcpro_geo.dsl import Program

from .errors import CompileError
from .types import GROUND, mesh_volume
from .volume import GRID_M

_REL_TOL = 1e-7


def _local_polygons(program: Program, layers) -> list[Polygon]:
    """Contours as shapely polygons about the program's first vertex (precise areas at CRS scale)."""
    x0, y0 = program.layers[0].contour[0]
    return [Polygon([(x - x0, y - y0) for x, y in l.contour]) for l in layers]


def expected_volume(program: Program) -> float:
    """Exact volume of the union of the layer solids: slab decomposition for flat programs, the
    cross-section integral of :mod:`.volume` when a layer has a pitched roof."""
    if any(l.pitched for l in program.layers):
        from .volume import roofed_volume

        return roofed_volume(program)
    base, top = program.base_z(), program.top_z()
    levels = sorted(set(base.values()) | set(top.values()))
    polys = dict(zip((l.name for l in program.layers), _local_polygons(program, program.layers)))
    total = 0.0
    for z0, z1 in zip(levels[:-1], levels[1:]):
        active = [polys[n] for n in polys if base[n] <= z0 and top[n] >= z1]
        if active:
            total += shapely.union_all(active, grid_size=GRID_M).area * (z1 - z0)
    return total


def sum_of_layer_volumes(program: Program) -> float:
    return sum(abs(l.area) * l.h for l in program.layers)


def footprint_area(program: Program) -> float:
    """Area of the union of the root contours: what the ground surface must cover."""
    return float(shapely.union_all(_local_polygons(program, program.roots()), grid_size=GRID_M).area)


def _tri_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    v = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)  # edge vectors: no cancellation


def edge_pairing(faces) -> tuple[bool, bool]:
    """(closed, consistently wound) of a triangle mesh, by its vertex indices as they stand: closed
    where every edge belongs to exactly two triangles, consistently wound where each such pair runs
    along it in opposite directions (trimesh's ``is_watertight`` and ``is_winding_consistent`` with
    ``process=False``, the same answers without importing trimesh, which a worker process would
    otherwise load, with networkx and scipy, for this check alone). An empty mesh is neither."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if not len(f):
        return False, False
    e = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)  # each triangle's directed edges
    lo, hi = e.min(axis=1), e.max(axis=1)
    key = lo * (int(hi.max()) + 1) + hi  # the undirected edge as one integer
    order = np.argsort(key, kind="stable")
    _, start, count = np.unique(key[order], return_index=True, return_counts=True)
    if not (count == 2).all():
        return False, False
    a, b = e[order[start]], e[order[start + 1]]
    return True, bool((a[:, 1] == b[:, 0]).all())


def program_top(program: Program) -> float:
    """The highest point of the program's solids: a layer's base plus its height and roof rise."""
    base = program.base_z()
    return max(base[l.name] + l.h + (l.roof.rise if l.pitched else 0.0) for l in program.layers)


def ground_area(program: Program, vertices, faces, face_kind, scale_m: float) -> float:
    """The area of the mesh's ground surface: its GROUND triangles at the program's ground height."""
    v = vertices[faces]
    at_ground = np.all(np.abs(v[:, :, 2] - program.ground_z) <= 1e-8 * scale_m, axis=1)
    return float(_tri_areas(vertices, faces)[(face_kind == GROUND) & at_ground].sum())


def check_solid(program: Program, vertices, faces, face_kind, scale_m: float) -> float:
    """Raise :class:`CompileError` unless the mesh is a closed, outward solid of the right volume
    whose ground surface covers the roots' footprint; return the mesh volume."""
    closed, consistent = edge_pairing(faces)
    if not closed:
        raise CompileError("not_watertight", "the mesh has open or non-manifold edges")
    if not consistent:
        raise CompileError("not_watertight", "the mesh's triangles are not consistently wound")
    volume = mesh_volume(vertices, faces)
    want = expected_volume(program)
    if abs(volume - want) > _REL_TOL * want + 1e-12 * scale_m**3:
        raise CompileError("volume_mismatch", f"mesh volume {volume:.9g} differs from the program's {want:.9g}")
    top = program_top(program)
    if abs(float(vertices[:, 2].max()) - top) > 1e-8 * scale_m:
        raise CompileError("height_mismatch", f"the mesh's top {float(vertices[:, 2].max()):.9g} is not the program's {top:.9g}")
    ground = ground_area(program, vertices, faces, face_kind, scale_m)
    want_fp = footprint_area(program)
    if abs(ground - want_fp) > _REL_TOL * want_fp + 1e-12 * scale_m**2:
        raise CompileError(
            "footprint_mismatch", f"ground surface area {ground:.9g} differs from the roots' footprint {want_fp:.9g}"
        )
    return volume
