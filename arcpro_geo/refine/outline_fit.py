"""The fitted-roof candidate for a single building's cloud, with or without its footprint.

``arcpro run`` always knows a building's footprint and keeps, per building, the best fitting of
the model's program, the learning-free fitted roofs on the footprint (:mod:`.parts_fit`) and the
footprint LOD1. A single cloud given to ``arcpro predict`` has no footprint unless the user passes
one, so the outline is derived from the points themselves (:func:`cloud_outline`): the concave
hull of the points' plan positions (walls and roof edges project onto the building's outline),
simplified to the grammar's vertex limit. The fitted parts on that outline are then compared
with the model's program by the same measure the run uses, the RMSE of the points' distances to
each compiled surface, and the better one is kept (:func:`choose_program`).

Measured on the Den Haag references under the paper's sparse-sampling protocol (a few hundred
points, walls and holes, no footprint): a convex hull is a little worse than the concave hull with
``CONCAVE_RATIO`` 0.3, a tighter hull (0.15) cuts into the building, and squaring the hull's
corners (the ``--footprints auto`` regularisation) moves it off the walls; the one-sided RMSE
chooses between the candidates better than best-of-K's two-sided distance does
(``benchmarks/outline_choice.py``, ``docs/bench/outline_choice.json``; docs/model.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from arcpro_geo.dsl import Program

from .outline import simplify_outline

#: shapely's ``concave_hull`` ratio for a cloud's outline (0: tightest, 1: the convex hull).
CONCAVE_RATIO = 0.3
#: With a known ground height, points this close above it (or below it) are left out of the
#: outline: a cloud cut out of a city with a box keeps the ground around the building.
GROUND_CLEARANCE_M = 0.5
#: Fewest points an outline is derived from, and fitted to.
MIN_OUTLINE_POINTS = 10
#: The fitted candidate replaces the model's program only where its RMSE is lower by more than
#: this (m): a tie keeps the model's program.
TIE_M = 1e-6


def cloud_outline(points: np.ndarray, ground_z: float | None = None) -> tuple[tuple[float, float], ...] | None:
    """The outline of one building's cloud as a CCW ring of at most the grammar's vertex count (the
    points' frame), or None where the points span no area. With ``ground_z``, points within
    ``GROUND_CLEARANCE_M`` of the ground are left out where enough others remain."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 2:
        raise ValueError(f"expected (N, 3) points, got shape {pts.shape}")
    if ground_z is not None and pts.shape[1] >= 3:
        above = pts[:, 2] > ground_z + GROUND_CLEARANCE_M
        if above.sum() >= MIN_OUTLINE_POINTS:
            pts = pts[above]
    if len(pts) < MIN_OUTLINE_POINTS:
        return None
    hull = shapely.concave_hull(shapely.MultiPoint(pts[:, :2]), ratio=CONCAVE_RATIO)
    if hull.geom_type not in ("Polygon", "MultiPolygon") or hull.area <= 0:
        return None
    return simplify_outline(hull)


@dataclass(frozen=True)
class RoofChoice:
    """What :func:`choose_program` kept, and why."""

    program: Program            # the kept program (the points' frame)
    source: str                 # "model" or "roof_fit"
    outline: str | None         # the fitted candidate's outline: "footprint", "cloud", or None (none fitted)
    model_rmse_m: float | None  # RMSE of the points to the model's surface (None: it does not compile)
    fit_rmse_m: float | None    # RMSE of the points to the fitted roofs' surface (None: none fitted)
    parts: int = 0              # the fitted candidate's parts

    def to_dict(self) -> dict:
        return {"source": self.source, "outline": self.outline, "model_rmse_m": self.model_rmse_m,
                "roof_fit_rmse_m": self.fit_rmse_m, "roof_fit_parts": self.parts}


def _surface_rmse(program: Program, pts: np.ndarray) -> float | None:
    from arcpro_geo.compiler import CompileError, compile_program
    from arcpro_geo.metrics.fit import point_fit

    try:
        model = compile_program(program)
    except CompileError:
        return None
    return point_fit(pts, model).rmse_m  # the model's own vertices and faces, as the run fits them


def fitted_roofs(points: np.ndarray, ring, ground_z: float, max_parts: int = 6) -> tuple[Program, float, int] | None:
    """(program in the points' frame, RMSE of the points to its surface, parts) of the fitted roofs
    on ``ring`` standing on ``ground_z``, or None where none can be fitted or compiled. Where the
    compiler refuses the parts (a sliver between two of them), the search's previous step is
    tried, and so on, as the run does."""
    from arcpro_geo.refine.parts_fit import fit_parts

    pts = np.asarray(points, dtype=np.float64)
    if ring is None or len(pts) < MIN_OUTLINE_POINTS:
        return None
    ring = np.asarray(ring, dtype=np.float64)
    ox, oy = (float(v) for v in ring.mean(axis=0))  # a local frame: the compiler works in float32
    local = pts - (ox, oy, ground_z)
    found = fit_parts(ring - (ox, oy), local, max_parts)
    if found is None:
        return None

    def attempt(program: Program):
        world = program.affine(1.0, ox, oy, ground_z)
        rmse = _surface_rmse(world, pts)
        return None if rmse is None else (world, rmse, len(world.layers))

    return found.first(attempt)


def choose_program(program: Program, points: np.ndarray, ring=None, ground_z: float | None = None,
                   max_parts: int = 6) -> RoofChoice:
    """The better fitting of ``program`` (the model's) and the fitted roofs on ``ring`` (the
    building's footprint; None: the cloud's own outline, :func:`cloud_outline`), by the RMSE of
    ``points`` to each compiled surface. The fitted roofs stand on ``ground_z``, or on the model's
    ``SetGround`` height where it is None."""
    pts = np.asarray(points, dtype=np.float64)
    ground = float(program.ground_z if ground_z is None else ground_z)
    outline = "footprint" if ring is not None else "cloud"
    if ring is None:
        ring = cloud_outline(pts, ground)
    model_rmse = _surface_rmse(program, pts)
    fitted = fitted_roofs(pts, ring, ground, max_parts) if ring is not None else None
    if fitted is None:
        return RoofChoice(program, "model", None, model_rmse, None)
    fit_program, fit_rmse, n = fitted
    if model_rmse is None or fit_rmse < model_rmse - TIE_M:
        return RoofChoice(fit_program, "roof_fit", outline, model_rmse, fit_rmse, n)
    return RoofChoice(program, "model", outline, model_rmse, fit_rmse, n)
