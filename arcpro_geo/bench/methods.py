"""The methods a benchmark compares, run on exactly the same :class:`BenchCase` inputs.

- ``arcpro``: the learned model, greedy grammar-masked decoding (the paper's setting);
- ``arcpro-bestk``: best-of-K: K candidates per building, each compiled and scored by its fit
  to the input points, the best kept;
- ``arcpro-refine``: best-of-K followed by the continuous refinement of heights and vertices;
- ``arcpro-heights``: greedy decoding followed by the learning-free height refit
  (:mod:`arcpro_geo.refine.heights`: every layer's eave and roof rise fitted to its points, kept
  where it fits them better), as ``arcpro run`` does by default;
- ``arcpro-roof-fit``: ``arcpro-heights``, then the learning-free fitted roofs on the cloud's own
  outline (its concave hull; :mod:`arcpro_geo.refine.outline_fit`) kept instead where the points
  lie closer to their surface: what ``arcpro predict`` gives by default for a cloud without a
  footprint (the model still sees no footprint);
- ``obb``, ``hull-extrusion``, ``footprint-lod1``, ``ransac``: the baselines of
  :mod:`arcpro_geo.bench.baselines`; only ``footprint-lod1`` is given the case's footprint (the
  model and the other baselines see the points and the ground height alone).

The model is used only through ``arcpro_geo.model``'s ``Predictor`` (``Predictor.load(path)`` and
``predict(list_of_points, ground_z=...)``), so this module never imports torch. Each method
returns one :class:`Prediction` per case; a failure (no program, a compile error, a baseline that
gives up) is a Prediction without mesh and with the reason, which is what R_s counts. Time per
building is wall time: for the model, a batch's time (encode, decode, compile) divided by its size.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from arcpro_geo.bench.cases import BenchCase

BASELINE_METHODS = ("obb", "hull-extrusion", "footprint-lod1", "ransac")
#: Baselines whose output is one extruded outline (their #n is the outline's vertex count).
EXTRUSION_METHODS = ("obb", "hull-extrusion", "footprint-lod1")
#: The model methods: (candidates K, continuous refinement, height refit, fitted roofs on the
#: cloud's outline). K > 1 decodes K beams.
ARCPRO_METHODS: dict[str, tuple[int, bool, bool, bool]] = {
    "arcpro": (1, False, False, False),
    "arcpro-bestk": (8, False, False, False),
    "arcpro-refine": (8, True, False, False),
    "arcpro-heights": (1, False, True, False),
    "arcpro-roof-fit": (1, False, True, True),
}
METHODS = tuple(ARCPRO_METHODS) + BASELINE_METHODS


@dataclass(frozen=True, eq=False)
class Prediction:
    """One method's output for one case: a mesh (trimesh) or None with the reason."""

    mesh: Any
    program: Any            # the decoded Program for model methods, None otherwise
    seconds: float          # wall time for this building
    error: str | None = None


def parse_methods(text: str | Sequence[str]) -> tuple[str, ...]:
    names = [m.strip() for m in (text.split(",") if isinstance(text, str) else text) if m.strip()]
    unknown = [m for m in names if m not in METHODS]
    if unknown or not names:
        raise ValueError(f"unknown method(s) {unknown or '(none given)'}; known: {', '.join(METHODS)}")
    return tuple(dict.fromkeys(names))


class PredictorUnavailable(RuntimeError):
    """The model cannot run a method: no checkpoint, or a decoding option it does not offer."""


def load_predictor(path: str | None):
    """``arcpro_geo.model``'s Predictor for checkpoint ``path`` (None: the shipped default)."""
    from arcpro_geo.model.checkpoint import CheckpointError
    from arcpro_geo.model.predictor import Predictor

    try:
        return Predictor.load(path)
    except CheckpointError as e:
        raise PredictorUnavailable(str(e)) from e


def predict_options(method: str, best_of: int | None = None) -> dict:
    """Keyword arguments of ``Predictor.predict`` for ``method``: greedy decoding, or best-of-K
    over K beam-search candidates (``best_of`` overrides K), optionally refined, optionally with its
    heights refitted, optionally against the fitted roofs on the cloud's outline."""
    from arcpro_geo.model.decode import Strategy

    k, refine, heights, roof_fit = ARCPRO_METHODS[method]
    if k > 1 and best_of is not None:
        k = best_of
    strategy = Strategy() if k == 1 else Strategy(kind="beam", beam_size=k, candidates=k)
    opts = {"strategy": strategy}
    if refine:
        opts["refine"] = True
    if heights:
        opts["heights"] = True
    if roof_fit:
        opts["roof_fit"] = True
    return opts


def check_method(method: str, predictor, case: BenchCase, best_of: int | None = None) -> str | None:
    """Why ``method`` cannot run with this predictor (tried on one case), or None. A missing
    option must not end up as a table row of plain greedy decoding under another name."""
    if method in BASELINE_METHODS:
        from arcpro_geo.bench.baselines import NEEDS_FOOTPRINT

        if method in NEEDS_FOOTPRINT and case.footprint is None:
            return "no footprints in this dataset"
        return None
    if predictor is None:
        return "no model"
    try:
        predictor.predict([case.points_m], ground_z=[case.ground_z], **predict_options(method, best_of))
    except (ImportError, NotImplementedError, TypeError) as e:
        return f"{type(e).__name__}: {e}"
    except ValueError:
        return None  # a bad cloud is a per-building failure, not a missing option
    return None


def run_method(method: str, cases: Sequence[BenchCase], predictor=None, batch_size: int = 32,
               best_of: int | None = None) -> list[Prediction]:
    """``method`` on every case, in order."""
    if method in BASELINE_METHODS:
        return [_run_baseline(method, c) for c in cases]
    if method not in ARCPRO_METHODS:
        raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    if predictor is None:
        raise PredictorUnavailable(f"method {method} needs a model (Predictor)")
    opts = predict_options(method, best_of)
    out: list[Prediction] = []
    for i in range(0, len(cases), batch_size):
        out.extend(_run_model_batch(predictor, list(cases[i:i + batch_size]), opts))
    return out


def _run_baseline(method: str, case: BenchCase) -> Prediction:
    from arcpro_geo.bench.baselines import BASELINES, NEEDS_FOOTPRINT

    t0 = time.perf_counter()
    footprint = case.footprint if method in NEEDS_FOOTPRINT else None
    if method in NEEDS_FOOTPRINT and footprint is None:
        return Prediction(None, None, 0.0, "no footprint")
    try:
        mesh = BASELINES[method](case.points_m, footprint=footprint, ground_z=case.ground_z)
        err = None if mesh is not None else f"{method} produced no solid"
    except (ValueError, RuntimeError) as e:  # geometry libraries raise these on degenerate input
        mesh, err = None, f"{type(e).__name__}: {e}"
    return Prediction(mesh, None, time.perf_counter() - t0, err)


def _predict(predictor, points: list[np.ndarray], ground: list, opts: dict) -> list:
    """Programs (or None / an exception) per building. A batch that raises is retried one
    building at a time so one bad input costs only itself."""
    try:
        return list(predictor.predict(points, ground_z=ground, **opts))
    except (ValueError, RuntimeError) as batch_error:
        out = []
        for p, g in zip(points, ground):
            try:
                out.append(predictor.predict([p], ground_z=[g], **opts)[0])
            except (ValueError, RuntimeError) as e:
                out.append(e)
        if all(isinstance(o, Exception) for o in out):
            raise batch_error
        return out


def _run_model_batch(predictor, cases: list[BenchCase], opts: dict) -> list[Prediction]:
    from arcpro_geo.compiler import compile_program

    t0 = time.perf_counter()
    ground = [c.ground_z for c in cases]
    programs = _predict(predictor, [c.points_m for c in cases], ground, opts)
    results = []
    for c, prog in zip(cases, programs):
        if prog is None or isinstance(prog, Exception):
            results.append((None, None, f"no program: {prog}" if prog is not None else "no program"))
            continue
        if not hasattr(prog, "layers") and hasattr(prog, "program"):
            prog = prog.program  # a result object carrying the program
        try:
            results.append((compile_program(prog, id=c.id).to_trimesh(), prog, None))
        except ValueError as e:  # CompileError is a ValueError
            results.append((None, prog, f"compile failed: {e}"))
    per = (time.perf_counter() - t0) / max(len(cases), 1)
    return [Prediction(m, p, per, e) for m, p, e in results]


def program_stats(program) -> dict:
    """Structure of a program for the synthetic columns: layers, total and root vertex counts."""
    if program is None:
        return {"n_layers": None, "n_contour_vertices": None, "root_vertices": None}
    return {"n_layers": len(program.layers),
            "n_contour_vertices": int(sum(len(l.contour) for l in program.layers)),
            "root_vertices": len(program.layers[0].contour)}


def extrusion_stats(mesh) -> dict:
    """The program-equivalent structure of an extrusion baseline: one layer whose
    contour is the set of distinct vertices on the ground plane."""
    if mesh is None:
        return program_stats(None)
    v = np.asarray(mesh.vertices)
    ground = v[np.abs(v[:, 2] - v[:, 2].min()) < 1e-6][:, :2]
    n = len(np.unique(np.round(ground, 6), axis=0))
    return {"n_layers": 1, "n_contour_vertices": n, "root_vertices": n}
