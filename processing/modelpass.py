"""The batched model pass: a batch of ``BuildingTile``s -> one ``BuildingResult`` each.

predict (one batched call) -> ground prior -> footprint prior (optional) -> compile -> fit of the
building's points to the mesh -> the fitted roof candidate (optional: the footprint split into
roofed parts fitted to the points, :mod:`arcpro_geo.refine.parts_fit`) -> verdict. Of the model's
program and the fitted candidate, the one that fits the points better is kept (``source`` says
which); it is ``ok`` only if it fits at least as well as the footprint LOD1 extrusion, otherwise
the extrusion is kept and the building is ``degraded`` (``lod1_fits_better``). A building whose
prediction cannot be used at all (the predictor raised on it, the program does not compile) is
``failed`` with the reason, and still gets the LOD1 extrusion as its model where one can be built
(``fallback="lod1"``). A predictor error on the whole batch is retried building by building, so
only the culprit fails; when every building of a batch of several fails the same way, the machinery
itself is broken (the model cannot run): :class:`BatchFailedError` stops the run.

Every value of a result is a pure function of the building, the model and the options, never of
which other buildings share its batch, so any engine and any resume give identical output.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import shapely
import shapely.affinity

from arcpro_geo.compiler import CompileError, compile_program
from arcpro_geo.dsl import MIN_LAYER_AREA_M2, Program, drop_small_layers, program_to_json, repair_program_report
from arcpro_geo.metrics.fit import point_fit, prism_fit
from arcpro_geo.refine.heights import refit_heights
from arcpro_geo.refine.outline import simplify_outline
from arcpro_geo.refine.parts_fit import fit_parts, level_layers

from .predictor import Predicted, PredictorSpec, get_predictor, predict_with_repairs
from .prior import MIN_LAYER_H_M, apply_footprint_prior, apply_ground_prior, fill_footprint, lod1_program
from .results import BuildingResult

log = logging.getLogger(__name__)

#: The fitted roof candidate needs at least this many points: with the footprint known, an eave
#: height and a rise are two numbers, and the choice against the LOD1 extrusion guards the rest.
#: On Delft thinned to 0.3 points/m2, the 43 buildings with 3-9 points got 0.200 m median RMSE
#: against their dense points from the fit, 0.434 m from the LOD1 (docs/model_gis.md).
MIN_FIT_POINTS = 3

#: Fit RMSEs this close (m) are equal: a program's fit is measured in CRS coordinates through its
#: mesh, the LOD1 extrusion's in closed form in the local frame, and the same roof gives both to
#: within rounding (a flat roof at the LOD1's height must not lose to it by 1e-9 m).
FIT_TIE_M = 1e-6

#: Whether the fitted parts are also measured with their flat parts at the LOD1 percentile
#: (:func:`_fitted_candidate`); off only to measure what it buys (benchmarks/roof_fit_ablation.py).
FLATS_VARIANT = True

#: Reason codes of degraded / failed buildings decided in this pass (docs/run.md).
REASONS = {
    "predict_failed": "the predictor raised an error for this building (LOD1 fallback, counted as failed)",
    "compile_failed": "the predicted program does not compile to a valid solid (LOD1 fallback, counted as failed)",
    "lod1_fits_better": "the footprint LOD1 extrusion fits the building's points better than any program: it is kept",
    "poor_fit": "(with --no-fit-vs-lod1) the prediction fits its points worse than the LOD1 extrusion, and worse "
                "than fallback_rmse_m",
    "no_fallback": "the LOD1 fallback could not be built either (unusable footprint or heights)",
    "few_points": "fewer points than the model accepts (but at least min_points): the model is not asked; the "
                  "fitted roof is kept where it fits the points better than the footprint LOD1 extrusion (ok), "
                  "otherwise the extrusion (degraded)",
    "unclassified_points": "(on ok buildings too) the footprint held no (or too few) points of the building classes: "
                           "its unclassified points were selected by height above ground (the message says how)",
    "internal_error": "an unexpected error while processing this building (message has the details)",
}


class BatchFailedError(RuntimeError):
    """Every building of a batch failed in the predictor with the same error: not a per-building
    verdict but broken machinery (the run stops; what was recorded stays for the resume)."""


@dataclass(frozen=True)
class PassOptions:
    footprint_prior: bool = True
    prior_iou: float = 0.6
    prior_snap_m: float = 1.0
    fallback_rmse_m: float = 1.5
    lod1_percentile: float = 70.0
    fit_vs_lod1: bool = True
    roof_fit: bool = True
    roof_fit_parts: int = 1
    #: the model is not asked where the fitted roof already fits the points to this RMSE (m); 0: always
    model_skip_rmse_m: float = 0.0
    #: the model's heights refitted to the points (:mod:`arcpro_geo.refine.heights`), kept where better
    height_refit: bool = True

    @classmethod
    def from_run(cls, o) -> "PassOptions":
        return cls(o.footprint_prior, o.prior_iou, o.prior_snap_m, o.fallback_rmse_m, o.lod1_percentile,
                   o.fit_vs_lod1, o.roof_fit, o.roof_fit_parts, o.model_skip_rmse_m, o.height_refit)


def tile_name(key) -> str:
    return f"{key[0]}_{key[1]}"


def run_batch(tiles: Sequence, spec: PredictorSpec, opts: PassOptions) -> list[BuildingResult]:
    """Process one batch in this process (the model is loaded once per process)."""
    predictor = get_predictor(spec)
    floor = int(getattr(predictor, "min_points", 1))
    order = list(tiles)
    few = [t for t in order if t.n_points < floor]  # the model would refuse them: not asked
    done = {id(t): _few_points(t, floor, opts) for t in few}
    fitted = {}  # the fitted roof first where it may spare the model: id(tile) -> (_Building, candidate)
    if opts.roof_fit and opts.model_skip_rmse_m > 0:
        for t in order:
            if t.n_points >= floor:
                got = _fit_first(t, opts)
                if isinstance(got, BuildingResult):
                    done[id(t)] = got
                else:
                    fitted[id(t)] = got
    tiles = [t for t in order if id(t) not in done]
    points = [fitted[id(t)][0].pts if id(t) in fitted else t.xyz_local.astype(np.float64) for t in tiles]
    rings = None
    if getattr(predictor, "uses_footprints", False):  # the footprint in each tile's local frame
        rings = [simplify_outline(shapely.affinity.translate(t.footprint.polygon, -float(t.origin[0]),
                                                             -float(t.origin[1]))) for t in tiles]
    t0 = time.perf_counter()
    predicted, errors = _predict(predictor, points, rings) if tiles else ([], [])
    if len(tiles) > 1 and all(errors) and len(set(errors)) == 1:
        raise BatchFailedError(f"the predictor failed on every one of the {len(tiles)} buildings of a batch with "
                               f"the same error ({errors[0]}; first building {tiles[0].id}): the model or its "
                               "environment is broken, not the buildings")
    per_building = (time.perf_counter() - t0) / max(len(tiles), 1)
    for tile, pts, pred, err in zip(tiles, points, predicted, errors):
        done[id(tile)] = _finish(tile, pts, pred, err, per_building, opts, fitted.get(id(tile)))
    return [done[id(t)] for t in order]  # in the batch's order


def _fit_first(tile, opts: PassOptions):
    """The fitted roof candidate of a building before the model is asked: the building's result
    when that candidate fits its points to ``model_skip_rmse_m`` or better (the model is then not
    asked: on Delft, dense and thinned, and the demo city, it never beat such a candidate), else
    (the building's state, the candidate) for :func:`_finish`."""
    b = _Building(tile, tile.xyz_local.astype(np.float64), opts, 0.0)
    b.stage = "roof_fit"
    try:
        cand = _fitted_candidate(b)
        if cand is None or cand[1].rmse_m > opts.model_skip_rmse_m:
            return b, cand
        return _verdict(b, None, None, cand=cand,
                        skipped=f"the fitted roof fits the points to {cand[1].rmse_m:.2f} m RMSE (model_skip_rmse_m "
                                f"{opts.model_skip_rmse_m:g}): the model was not asked")
    except Exception as e:  # fault isolation: one building's unexpected error never stops the run
        return b.internal_error(e)


def _predict(predictor, points, rings=None) -> tuple[list[Predicted | None], list[str | None]]:
    n = len(points)
    try:
        preds = predict_with_repairs(predictor, points, [0.0] * n, rings)
        if len(preds) != n:
            raise RuntimeError(f"predictor returned {len(preds)} programs for {n} buildings")
        return list(preds), [None] * n
    except Exception as e:  # isolate: retry one by one so that only the failing building fails
        if n == 1:
            return [None], [f"{type(e).__name__}: {e}"]
        log.warning("batch prediction failed (%s); retrying building by building", e)
        out = [_predict(predictor, [p], None if rings is None else [r]) for p, r in zip(points, rings or [None] * n)]
        return [o[0][0] for o in out], [o[1][0] for o in out]


class _Building:
    """The per-building part of the pass; ``stage`` tracks where an unexpected error happened."""

    def __init__(self, tile, pts_local: np.ndarray, opts: PassOptions, predict_s: float):
        self.tile, self.pts, self.opts = tile, pts_local, opts
        self.ox, self.oy, self.oz = (float(v) for v in tile.origin)
        self.footprint = shapely.affinity.translate(tile.footprint.polygon, -self.ox, -self.oy)
        self.timings = {"predict": predict_s}
        self.stage = "predict"
        self.repairs: tuple = ()
        self.world_repairs: tuple = ()
        self._models: list = []  # (world program, its compiled model): the export reuses the chosen one

    def result(self, status, program: Program | None, fit=None, reason=None, message=None,
               fallback: str | None = None, source: str | None = None) -> BuildingResult:
        note = getattr(self.tile.stats, "note", None)
        if note:  # the points were picked by the unclassified fallback: say so
            message = note if not message else f"{message}; {note}"
            reason = reason or "unclassified_points"
        return BuildingResult(
            id=self.tile.id, status=status, reason=reason, stage=None if status == "ok" else self.stage,
            message=message, program=None if program is None else program_to_json(program),
            timings_s={k: round(v, 6) for k, v in self.timings.items()},
            fit_rmse=None if fit is None else fit.rmse_m, fit_p90=None if fit is None else fit.p90_m,
            tile=tile_name(self.tile.tile), n_points=self.tile.n_points, fallback=fallback, repairs=self.repairs,
            source=source if source is not None else ("lod1" if fallback == "lod1" else None),
            model=next((m for w, m in self._models if w is program), None) if program is not None else None)

    def internal_error(self, e: Exception) -> BuildingResult:
        """``failed`` with ``internal_error``: an unexpected error in this building (logged with its
        stage), which never stops the run."""
        log.exception("building %s: unexpected error in stage %s", self.tile.id, self.stage)
        return self.result("failed", None, reason="internal_error", message=f"{type(e).__name__}: {e}")

    def timed(self, stage: str, fn, *args):
        self.stage = stage
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            self.timings[stage] = self.timings.get(stage, 0.0) + time.perf_counter() - t0

    def world(self, local: Program) -> Program:
        return local.affine(1.0, self.ox, self.oy, self.oz)

    def compiled(self, local: Program, predicted: bool = False):
        """(world program, model, fit) of a local-frame program; CompileError propagates.

        A predicted program is repaired once more in CRS coordinates: moving a valid program by
        the origin (~1e5 m) rounds its vertices, which can make a thin contour cross itself; what
        that repair changed is kept in ``world_repairs`` (added to the result's repairs when the
        program is used), as are its layers smaller than ``MIN_LAYER_AREA_M2`` (dropped with their
        children; a program with no root layer left raises ``invalid_program``)."""
        world = self.world(local)
        if predicted:
            world, repairs = repair_program_report(world)
            self.world_repairs = tuple(dict(r.to_dict(), detail=f"in CRS coordinates: {r.detail}") for r in repairs)
            world, small = drop_small_layers(world, MIN_LAYER_AREA_M2)
            if world is None:
                raise CompileError("invalid_program", f"every root layer of the predicted program is smaller than "
                                                      f"{MIN_LAYER_AREA_M2:g} m2 ({small[0].detail})")
            self.world_repairs += tuple(r.to_dict() for r in small)
        model = self.timed("compile", _exportable, world, self.tile.id)
        fit = self.timed("fit", point_fit, self.pts + (self.ox, self.oy, self.oz), model)
        self._models.append((world, model))
        return world, model, fit

    def compiled_only(self, local: Program) -> Program:
        """The world program of ``local`` once its model is compiled (kept for the export)."""
        world = self.world(local)
        self._models.append((world, self.timed("compile", _exportable, world, self.tile.id)))
        return world

    def lod1(self, reason: str, message: str):
        """((world program, fit), None) of the footprint LOD1 extrusion, or (None, the ``failed``
        result with ``reason`` saying why it cannot be built); the stage is left as it was."""
        stage = self.stage
        local = self.timed("fallback", lod1_program, self.footprint, self.pts, self.opts.lod1_percentile)
        if local is None:
            self.stage = stage
            return None, self.result("failed", None, reason=reason, message=f"{message}; {REASONS['no_fallback']}")
        try:
            world, _, fit = self.compiled(local)
        except CompileError as e:
            self.stage = stage
            return None, self.result("failed", None, reason=reason, message=f"{message}; LOD1 fallback: {e}")
        self.stage = stage
        return (world, fit), None

    def fallback(self, reason: str, message: str) -> BuildingResult:
        """The prediction is unusable: ``failed`` with ``reason``, and the footprint LOD1 extrusion
        as its model when that can be built (``fallback="lod1"``)."""
        built, failed = self.lod1(reason, message)
        if failed is not None:
            return failed
        return self.result("failed", *built, reason=reason, message=f"{message}; LOD1 fallback written",
                           fallback="lod1")


def _exportable(program: Program, id: str):
    """The model of ``program`` as the city files will carry it: its surfaces checked once rounded
    to millimetres (a solid val3dity would refuse raises ``CompileError``, and the next candidate,
    or the footprint LOD1, is taken)."""
    return compile_program(program, id, exportable=True)


def _flats_at_percentile(program: Program, pts: np.ndarray, percentile: float) -> Program | None:
    """``program`` with every flat part's height at the ``percentile`` of its own points' heights
    (the LOD1 extrusion's rule, part by part; heights then within ``parts_fit.LEVEL_TOL_M`` of each
    other levelled, as the parts fit does), or None when no part changes."""
    heights, weights = [l.h for l in program.layers], [0] * len(program.layers)
    for k, layer in enumerate(program.layers):
        if layer.roof is None and layer.parent is None:
            inside = shapely.contains_xy(shapely.Polygon(layer.contour), pts[:, 0], pts[:, 1])
            if inside.any():
                h = float(np.percentile(pts[inside, 2], percentile))
                if np.isfinite(h) and h >= MIN_LAYER_H_M:
                    heights[k], weights[k] = h, int(inside.sum())
    # heights within the parts fit's tolerance get one (parts_fit.LEVEL_TOL_M: no sliver walls)
    moved = [dataclasses.replace(l, h=h) if h != l.h else l for l, h in zip(program.layers, heights)]
    layers = level_layers(moved, [w or 1 for w in weights])
    return Program(program.ground_z, layers) if layers != program.layers else None


def _fitted_candidate(b: "_Building"):
    """(world program, fit) of the learning-free roof candidate, or None.

    Two variants of the fitted parts are measured and the better-fitting kept: flat parts at the
    mean of their points' heights (the least-squares roof), and at the ``lod1_percentile`` of them
    (the LOD1 extrusion's height, which the point-to-surface RMSE favours: points below a roof but
    near a wall count by their distance to the wall). So a flat roof on the footprint never fits
    worse than the LOD1 extrusion, which is that same roof at that height. Where the compiler
    refuses both (a part's sliver edge), the parts of the search's step before are tried, and so on.
    """
    ring = simplify_outline(b.footprint)
    if ring is None or len(b.pts) < MIN_FIT_POINTS:
        return None
    parts = b.timed("roof_fit", fit_parts, ring, b.pts, b.opts.roof_fit_parts)
    if parts is None:
        return None

    def attempt(fitted: Program):
        best = None
        variant = _flats_at_percentile(fitted, b.pts, b.opts.lod1_percentile) if FLATS_VARIANT else None
        for program in (fitted, variant):
            if program is None:
                continue
            try:
                world, _, fit = b.compiled(program)
            except CompileError:
                continue
            if best is None or fit.rmse_m < best[1].rmse_m:
                best = (world, fit)
        return best

    return parts.first(attempt)  # where the compiler refuses both, one split fewer


_UNFITTED = object()


def _refit(b: "_Building", local: Program, world: Program, fit, predicted_repairs: tuple):
    """(world program, fit, note) of the model's program with its heights refitted to the points
    (:func:`arcpro_geo.refine.heights.refit_heights`), and of the same with the part of the
    footprint its roots leave uncovered added first (:func:`.prior.fill_footprint`), whichever
    compiles and fits the points best where that is better than the decoded heights (``note`` says
    what changed; the result's repairs are then the prediction's and the chosen program's own in
    CRS coordinates), else the decoded one (note None)."""
    stage = b.stage
    best = (world, fit, None, None)
    candidates = [(local, None)]
    filled = b.timed("height_refit", fill_footprint, local, b.footprint, b.pts)
    if filled is not None:
        candidates.append((filled, len(filled.layers) - len(local.layers)))
    try:
        for program, n_added in candidates:
            refit = b.timed("height_refit", refit_heights, program, b.pts)
            if not refit.changed and n_added is None:
                continue
            try:
                rworld, _, rfit = b.compiled(refit.program, predicted=True)
            except CompileError:
                continue
            if rfit.rmse_m + FIT_TIE_M < best[1].rmse_m:
                note = refit.summary()
                if n_added:
                    note = f"the footprint's uncovered part added as {n_added} root layer{'s' * (n_added > 1)}; {note}"
                best = (rworld, rfit, note, b.world_repairs)
    finally:
        b.stage = stage
    if best[2] is None:
        return world, fit, None
    b.repairs = predicted_repairs + best[3]
    return best[0], best[1], best[2]


def _verdict(b: "_Building", world: Program | None, fit, few: str | None = None, cand=_UNFITTED,
             skipped: str | None = None, note: str | None = None) -> BuildingResult | None:
    """Choose between the model's program, the fitted roof candidate and the footprint LOD1 by how
    well each fits the building's points (the RMSE of point-to-surface distances).

    ``few`` (the model was not asked: fewer points than it accepts; ``world`` and ``fit`` are None)
    is the message saying so: the reason is then ``few_points`` whatever is kept, and None is
    returned when there is no fitted candidate either (the caller keeps the LOD1). ``cand`` is the
    fitted candidate where it was fitted already; ``skipped`` (no model program either: it was not
    asked) the message saying why; ``note`` what was done to the model's program (its message where
    it is kept)."""
    opts, source = b.opts, "model"
    if opts.roof_fit:
        if cand is _UNFITTED:
            cand = _fitted_candidate(b)
        # a tie goes to the fitted roof (the model's program refitted on the footprint can be that very roof), as
        # when model_skip_rmse_m spares the model: the programs are the same with and without the skip
        if cand is not None and (world is None or cand[1].rmse_m <= fit.rmse_m + FIT_TIE_M):
            world, fit, source = cand[0], cand[1], "roof_fit"
    if world is None:
        return None
    reason = "few_points" if few else None

    def ok(detail: str | None = None):
        return b.result("ok", world, fit, source=source, reason=reason,
                        message=(note if source == "model" and note else skipped) if not few
                        else f"{few}: {detail or 'the fitted roof is kept'}")

    if not opts.fit_vs_lod1 and fit.rmse_m <= opts.fallback_rmse_m:
        return ok()
    lod1 = lod1_program(b.footprint, b.pts, opts.lod1_percentile)
    lfit = None
    if lod1 is not None:  # a prism's fit is closed-form: its mesh is only built when it is kept
        top = lod1.layers[0]
        lfit = b.timed("fit", prism_fit, top.contour, top.h, b.pts)
    if lfit is None or fit.rmse_m <= lfit.rmse_m + FIT_TIE_M:
        return ok(None if lfit is None else f"the fitted roof is kept (fit RMSE {fit.rmse_m:.2f} m, the footprint "
                                            f"LOD1 extrusion's {lfit.rmse_m:.2f} m)")
    try:
        lworld = b.compiled_only(lod1)
    except CompileError:
        return ok()
    b.stage = "fit"
    lead = f"{few}; " if few else (f"{skipped}; " if skipped else "")
    if opts.fit_vs_lod1:
        return b.result("degraded", lworld, lfit, reason=reason or "lod1_fits_better", fallback="lod1",
                        source="lod1", message=f"{lead}best program ({source}) fit RMSE {fit.rmse_m:.2f} m, the "
                                               f"footprint LOD1 extrusion's {lfit.rmse_m:.2f} m: the extrusion is kept")
    return b.result("degraded", lworld, lfit, reason=reason or "poor_fit", fallback="lod1", source="lod1",
                    message=f"{lead}best program ({source}) fit RMSE {fit.rmse_m:.2f} m > {opts.fallback_rmse_m:g} m "
                            f"and worse than the LOD1 extrusion's {lfit.rmse_m:.2f} m")


def _few_points(tile, floor: int, opts: PassOptions) -> BuildingResult:
    """A building with fewer points than the model accepts (reason ``few_points``): the fitted roof
    where it fits the points better than the footprint LOD1 extrusion (``ok``), otherwise that
    extrusion (``degraded``; ``failed`` when not even that builds)."""
    b = _Building(tile, tile.xyz_local.astype(np.float64), opts, 0.0)
    try:
        message = f"{tile.n_points} points, fewer than the {floor} the model accepts"
        kept = _verdict(b, None, None, few=message)
        if kept is not None:
            return kept
        b.stage = "fallback"
        built, failed = b.lod1("few_points", message)
        if failed is not None:
            return failed
        return b.result("degraded", *built, reason="few_points", fallback="lod1", source="lod1",
                        message=f"{message}: the footprint LOD1 extrusion is kept")
    except Exception as e:  # fault isolation: one building's unexpected error never stops the run
        return b.internal_error(e)


def _without_model(b: "_Building", cand, error: str) -> BuildingResult:
    """The model's program does not compile: the fitted roof candidate where there is one, judged
    against the footprint LOD1 as usual (the message says why the model's program was not taken),
    otherwise ``failed`` (``compile_failed``) with the LOD1 fallback."""
    if b.opts.roof_fit:
        kept = _verdict(b, None, None, cand=cand, skipped=f"the model's program does not compile ({error})")
        if kept is not None:
            return kept
    return b.fallback("compile_failed", error)


def _finish(tile, pts, predicted: Predicted | None, error, predict_s, opts: PassOptions,
            fitted=None) -> BuildingResult:
    """The building's result from the model's prediction; ``fitted`` is ``(_Building, candidate)``
    where :func:`_fit_first` fitted the roof before the model was asked."""
    b, cand = (_Building(tile, pts, opts, predict_s), _UNFITTED) if fitted is None else fitted
    b.timings["predict"] = predict_s
    b.stage = "predict"
    try:
        if predicted is None:
            return b.fallback("predict_failed", error or "no program")
        program = predicted.program
        b.repairs = tuple(dict(r) for r in predicted.repairs)
        plain = b.timed("ground_prior", apply_ground_prior, program, 0.0)
        local = plain
        if opts.footprint_prior:
            local = b.timed("footprint_prior", apply_footprint_prior, plain, b.footprint, opts.prior_iou,
                            opts.prior_snap_m).program
        try:
            world, _, fit = b.compiled(local, predicted=True)
        except CompileError as e:
            if local is plain:
                return _without_model(b, cand, str(e))
            try:  # the footprint prior made it uncompilable: keep the prediction without it
                world, _, fit = b.compiled(plain, predicted=True)
            except CompileError as e2:
                return _without_model(b, cand, str(e2))
        predicted_repairs = b.repairs
        b.repairs += b.world_repairs
        refit_note = None
        if opts.height_refit:
            world, fit, refit_note = _refit(b, local, world, fit, predicted_repairs)
        return _verdict(b, world, fit, cand=cand, note=refit_note)
    except Exception as e:  # fault isolation: one building's unexpected error never stops the run
        return b.internal_error(e)
