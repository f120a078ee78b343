"""``compile_program``: an architectural program -> one watertight LOD2 building model."""
from __future__ import annotations

import math

from arcpro_geo.dsl import DEFAULT_TOLERANCE, Program, ProgramError, Tolerance, check_program

from .build import program_scale, union_prisms
from .errors import CompileError
from .merge import merge_coplanar
from .postcheck import check_solid
from .types import BuildingModel


def program_tolerance(program: Program) -> Tolerance:
    """The check tolerance scaled to the program's extent (the default for unreadable extents)."""
    try:
        extent = program_scale(program)
    except (ValueError, TypeError):
        return DEFAULT_TOLERANCE
    return Tolerance.for_scale(extent) if math.isfinite(extent) and extent > 0 else DEFAULT_TOLERANCE


def compile_program(program: Program, id: str = "") -> BuildingModel:
    """Compile ``program`` into the union of its layer prisms as one closed, manifold mesh.

    The program is validated first; the union is built with manifold3d in a local frame, mapped back
    to exact float64 world coordinates, merged into the minimal set of planar polygonal surfaces
    (with holes) labelled ground/wall/roof and by layer, and re-triangulated. The post-conditions
    (watertight, exact volume, footprint coverage) are checked before returning.

    Raises :class:`CompileError` (a ValueError) with ``reason`` saying what failed.
    """
    try:
        check_program(program, program_tolerance(program))
    except ProgramError as e:
        raise CompileError("invalid_program", str(e)) from e
    raw = union_prisms(program)
    merged = merge_coplanar(raw)
    check_solid(program, merged.vertices, merged.faces, merged.face_kind, raw.scale_m)
    return BuildingModel(
        id=str(id),
        program=program,
        vertices=merged.vertices,
        faces=merged.faces,
        face_kind=merged.face_kind,
        face_layer=merged.face_layer,
        face_surface=merged.face_surface,
        surfaces=merged.surfaces,
    )
