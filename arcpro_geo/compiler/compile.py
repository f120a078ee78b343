"""``compile_program``: an architectural program -> one watertight LOD2 building model."""
from __future__ import annotations

import logging
import math

from arcpro_geo.dsl import DEFAULT_TOLERANCE, Program, ProgramError, Tolerance, check_program

from .build import program_scale, union_prisms
from .clean import adopt_parent_corners, clean_program, feature_length, separate_touching_siblings
from .errors import CompileError
from .merge import MergedMesh, merge_coplanar
from .parts import join_parts, part_programs
from .postcheck import check_solid
from .stitch import plan_groups, stitch_groups
from .surfacecheck import check_surfaces
from .types import BuildingModel

log = logging.getLogger(__name__)

#: Failures of the minimal re-triangulation that the union's own triangles do not have.
_MERGE_FAILURES = ("degenerate_surface", "triangulation_failed", "not_watertight", "invalid_surfaces")


def program_tolerance(program: Program) -> Tolerance:
    """The check tolerance scaled to the program's extent (the default for unreadable extents)."""
    try:
        extent = program_scale(program)
    except (ValueError, TypeError):
        return DEFAULT_TOLERANCE
    return Tolerance.for_scale(extent) if math.isfinite(extent) and extent > 0 else DEFAULT_TOLERANCE


def weld_program(program: Program, tol: Tolerance) -> Program:
    """The program without features shorter than :func:`~.clean.feature_length` (1e-3 of its
    extent): contour vertices within that distance of the segment between their neighbours are
    dropped (:func:`~.clean.clean_program`), child vertices within it of their parent's boundary
    are moved onto it, siblings' near-coincident vertices and walls made to coincide
    (:func:`snap_program`), and parent or sibling corners that lie on a layer's edge inserted into it
    (:func:`~.clean.adopt_parent_corners`); siblings touching at single points are parted there by
    the feature length (:func:`~.clean.separate_touching_siblings`).

    The checks let a child stick out of its parent by ``tol.length`` and treat closer vertices as
    the same; quantised, rounded and snapped programs do both all the time, and they carry vertices
    a fraction of a millimetre apart. Built as they are, such programs give walls and overhangs a
    few micrometres thick, which no face merging can make clean, and rings that repeat or cross
    themselves once a city file rounds them to millimetres; welded, the features coincide and
    merge. Nothing moves by more than the feature length, and a program without near-misses is
    returned unchanged. Should the welded program break a rule, only the near-misses within
    ``tol.length`` are welded.
    """
    from arcpro_geo.refine.snap import snap_program

    length = feature_length(tol)
    welded = snap_program(clean_program(program, length, tol), length, tol, sibling_edges=True)
    welded = separate_touching_siblings(adopt_parent_corners(welded, length, tol), length, tol)
    try:
        check_program(welded, tol)
    except ProgramError:
        return snap_program(program, tol.length, tol)
    return welded


def _compile_part(program: Program, tol: Tolerance, exportable: bool = False) -> MergedMesh:
    """The checked surfaces of one part (:mod:`.parts`): the minimal merge, or the union's own
    triangles where the minimal re-triangulation fails on near-degenerate input. Roots standing
    side by side are joined along their shared walls (:mod:`.stitch`); the boolean union of all
    prisms is the fallback should that fail."""
    groups = plan_groups(program, tol)
    if len(groups) > 1:
        try:
            return _merged(program, stitch_groups(program, groups, tol), exportable)
        except CompileError as e:
            log.debug("stitching the side-by-side roots failed (%s); taking the boolean union", e)
    return _merged(program, union_prisms(program), exportable)


def _merged(program: Program, raw, exportable: bool = False) -> MergedMesh:
    try:
        merged = merge_coplanar(raw)
        check_solid(program, merged.vertices, merged.faces, merged.face_kind, raw.scale_m)
        if exportable:
            check_surfaces(merged.vertices, merged.surfaces)
    except CompileError as e:
        if e.reason not in _MERGE_FAILURES:
            raise
        log.debug("minimal face merge failed (%s); keeping the union's triangles", e)
        merged = merge_coplanar(raw, minimal=False)
        check_solid(program, merged.vertices, merged.faces, merged.face_kind, raw.scale_m)
        if exportable:
            check_surfaces(merged.vertices, merged.surfaces)
    return merged


def compile_program(program: Program, id: str = "", *, exportable: bool = False) -> BuildingModel:
    """Compile ``program`` into the union of its layer prisms as one closed, manifold mesh.

    The program is validated first; the union is built with manifold3d in a local frame, mapped back
    to exact float64 world coordinates, merged into the minimal set of planar polygonal surfaces
    (with holes) labelled ground/wall/roof and by layer, and re-triangulated. The post-conditions
    (watertight, exact volume, footprint coverage) are checked before returning. Vertices within
    the check tolerance of their parent's boundary are welded onto it first (:func:`weld_program`);
    the model carries the welded program, which is the one its mesh is exactly the union of. Roots
    that only touch are built as separate parts (:mod:`.parts`), each a closed 2-manifold.

    With ``exportable``, the surfaces are also checked as a city file will carry them, rounded to
    millimetres (:mod:`.surfacecheck`; ``invalid_surfaces``): what ``arcpro run`` writes.

    Raises :class:`CompileError` (a ValueError) with ``reason`` saying what failed.
    """
    tol = program_tolerance(program)
    try:
        check_program(program, tol)
    except ProgramError as e:
        raise CompileError("invalid_program", str(e)) from e
    program = weld_program(program, tol)
    merged = join_parts(program, [(part, _compile_part(part, tol, exportable)) for part in part_programs(program, tol)])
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
