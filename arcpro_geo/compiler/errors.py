"""The compiler's one error type: a program that cannot become a valid solid, with a reason code."""
from __future__ import annotations

#: Reason codes a :class:`CompileError` may carry (stable: run reports and tests key on them).
REASONS = (
    "invalid_program",  # the program fails check_program
    "empty",  # the boolean union has no volume
    "boolean_failed",  # manifold3d reported an error status
    "degenerate_surface",  # a merged face lost its shape (fewer than 3 kept vertices)
    "triangulation_failed",  # earcut could not triangulate a merged face
    "not_watertight",  # the final mesh has open edges or inconsistent winding
    "volume_mismatch",  # the mesh volume differs from the program's exact volume
    "footprint_mismatch",  # the ground surface differs from the union of root contours
    "height_mismatch",  # the mesh's top is not the program's highest eave + rise
    "roof_failed",  # a pitched roof's solid could not be built (a degenerate subdivision)
    "stitch_failed",  # side-by-side roots could not be joined along their walls (the boolean union is the fallback)
    "invalid_surfaces",  # once rounded to millimetres (as the city files are) the surfaces are no valid solid
)


class CompileError(ValueError):
    """A program failed to compile; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, message: str):
        if reason not in REASONS:
            raise ValueError(f"unknown compile failure reason {reason!r}")
        self.reason = reason
        self.message = message
        super().__init__(f"{reason}: {message}")
