"""Points in, programs out: ``Predictor.load(path=None).predict(list_of_point_arrays)``.

Per building: subsample (deterministically) to the model's ``max_points``, normalise into the unit
cube (optionally the canonical frame), voxelise; buildings are batched by point count and decoded
under the grammar mask with the KV cache. Every candidate is decoded, repaired and snapped
(:func:`arcpro_geo.refine.snap_program`) in the unit frame, then de-normalised to world
coordinates. With several candidates (beam or samples), best-of-K keeps the one whose surface fits
the input points best (two-sided distance, :func:`arcpro_geo.model.surface.fit_error`); an optional
continuous refinement then adjusts heights and vertices against the points, and an optional
learning-free height refit (:func:`arcpro_geo.refine.heights.refit_heights`) each layer's eave
height and roof rise, kept where it fits the points better; and an optional learning-free
candidate, the fitted roofs on the building's footprint or, without one, on the cloud's own
outline (:func:`arcpro_geo.refine.outline_fit.choose_program`), kept where the points lie closer
to its surface than to the model's, as ``arcpro run`` keeps fitted roofs.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from arcpro_geo.dsl import (DEFAULT_TOLERANCE, Layer, Normalization, Program, ProgramError, Repair, check_program,
                            decode, polygon_area, repair_program_report)
from arcpro_geo.resources import default_weights

from .checkpoint import CheckpointError, load_model
from .data import footprint_to_unit, prepare_points, subsample
from .decode import Strategy, generate
from .encoder import collate_voxels
from .footprint import collate_footprints
from .surface import fit_error

DEFAULT_WEIGHTS = default_weights()
MIN_POINTS = 10
SNAP_BINS = 1.5   # snapping threshold, in numeric bins of the unit frame


@dataclass(frozen=True)
class Prediction:
    program: Program                 # world coordinates, passes check_program
    program_unit: Program            # the model's chosen candidate in the unit frame (before refinement)
    normalization: Normalization
    fit: float                       # two-sided point/surface distance (world units; nan if not scored)
    candidates: int
    refined: bool
    repairs: tuple[Repair, ...] = ()  # what repair_program changed in the chosen candidate (unit, then world)
    heights_refit: bool = False      # the height refit was kept (``predict_detailed(heights=True)``)
    source: str = "model"            # "model", or "roof_fit" where the fitted roofs were kept (``roof_fit=True``)
    roof_choice: dict | None = None  # ``roof_fit=True``: both candidates' RMSE to the points, the outline used


def _snap(p: Program, threshold: float) -> Program:
    """Snapping (paper §4.3), then merging stacked layers that snapping made identical to their
    parent (no geometry changes; see arcpro_geo.refine.simplify)."""
    from arcpro_geo.refine import merge_redundant_layers, snap_program

    try:
        q = snap_program(p, threshold)
        check_program(q)
    except ProgramError:
        q = p
    return merge_redundant_layers(q)


def _with_ground(p: Program, ground_z: float) -> Program:
    """Set the ground exactly to a known height; roots keep their decoded roof height."""
    layers = []
    for l in p.layers:
        if l.parent is None:
            top = p.ground_z + l.h
            h = top - ground_z if top - ground_z > 1e-3 * max(l.h, 1e-9) else l.h
            layers.append(Layer(l.name, l.parent, float(h), l.contour, l.roof))
        else:
            layers.append(l)
    return Program(float(ground_z), tuple(layers))


def _ccw(ring) -> np.ndarray:
    r = np.asarray(ring, dtype=np.float64)
    if len(r) > 3 and np.allclose(r[0], r[-1]):
        r = r[:-1]
    return r if polygon_area(r) >= 0 else r[::-1]


class Predictor:
    def __init__(self, model, meta: dict, device: str | torch.device = "cpu", min_points: int = MIN_POINTS):
        self.model, self.meta, self.device, self.min_points = model, meta, torch.device(device), min_points
        self.cfg, self.grammar = model.cfg, model.grammar

    @classmethod
    def load(cls, path: str | Path | None = None, device: str = "cpu", min_points: int = MIN_POINTS) -> "Predictor":
        """The checkpoint at ``path``, or the shipped default model when ``path`` is None."""
        p = Path(path) if path is not None else DEFAULT_WEIGHTS
        if path is None and not p.is_file():
            raise CheckpointError(f"the shipped default model is missing ({p}); pass a checkpoint path "
                                  "(e.g. --model runs/small/best.safetensors)")
        model, meta = load_model(p, device)
        return cls(model, meta, device, min_points)

    def check_cloud(self, points) -> str | None:
        """Why a cloud cannot be predicted, or None."""
        a = np.asarray(points)
        if a.ndim != 2 or a.shape[1] != 3:
            return f"expected an (N, 3) point array, got shape {a.shape}"
        if len(a) < self.min_points:
            return f"{len(a)} points, fewer than the minimum of {self.min_points}"
        if not np.isfinite(a).all():
            return "point cloud contains NaN or infinite coordinates"
        return None

    @property
    def uses_footprints(self) -> bool:
        """Whether the model reads footprints (``footprint_tokens``); others ignore them."""
        return bool(self.cfg.footprint_tokens)

    def predict(self, clouds: list[np.ndarray], ground_z=None, strategy: Strategy = Strategy(), **kw) -> list[Program]:
        """World-coordinate programs, one per cloud (see :meth:`predict_detailed`)."""
        return [p.program for p in self.predict_detailed(clouds, ground_z, strategy, **kw)]

    @torch.no_grad()
    def predict_detailed(self, clouds: list[np.ndarray], ground_z=None, strategy: Strategy = Strategy(),
                         refine: bool = False, batch_size: int = 32, footprints=None,
                         heights: bool = False, roof_fit: bool = False,
                         roof_fit_parts: int = 6) -> list[Prediction]:
        """``ground_z``: None or a per-building list of known ground heights (None entries free).
        ``heights``: refit each program's heights to its points (kept where it fits them better).
        ``roof_fit``: also fit up to ``roof_fit_parts`` roofed parts to the points on the
        building's footprint (or, without one, on the cloud's outline) and keep them where the
        points lie closer to their surface than to the model program's (``Prediction.source``).
        ``footprints``: None or a per-building list of footprint rings ((V, 2), same frame as the
        points; None entries: no footprint), read by models with ``footprint_tokens``.
        Raises ValueError naming every unusable cloud (check them first with :meth:`check_cloud`)."""
        bad = [(i, r) for i, c in enumerate(clouds) if (r := self.check_cloud(c)) is not None]
        if bad:
            raise ValueError("unusable point clouds: " + "; ".join(f"#{i}: {r}" for i, r in bad))
        grounds = list(ground_z) if ground_z is not None else [None] * len(clouds)
        if len(grounds) != len(clouds):
            raise ValueError(f"{len(grounds)} ground heights for {len(clouds)} clouds")
        rings = list(footprints) if footprints is not None else [None] * len(clouds)
        if len(rings) != len(clouds):
            raise ValueError(f"{len(rings)} footprints for {len(clouds)} clouds")
        for i, r in enumerate(rings):
            if r is not None and (np.asarray(r).ndim != 2 or np.asarray(r).shape[1] != 2 or len(r) < 3
                                  or not np.isfinite(np.asarray(r, dtype=np.float64)).all()):
                raise ValueError(f"footprint #{i}: expected a ring of at least 3 finite (x, y) vertices")
        order = np.argsort([len(c) for c in clouds], kind="stable")
        out: list[Prediction | None] = [None] * len(clouds)
        for s in range(0, len(order), batch_size):
            idx = order[s:s + batch_size]
            for i, pred in zip(idx, self._batch([clouds[i] for i in idx], [grounds[i] for i in idx], strategy, refine,
                                                [rings[i] for i in idx], heights, roof_fit, roof_fit_parts)):
                out[i] = pred
        return out

    def _batch(self, clouds, grounds, strategy: Strategy, refine: bool, rings=None,
               heights: bool = False, roof_fit: bool = False, roof_fit_parts: int = 6) -> list[Prediction]:
        g = self.grammar
        prepared = [prepare_points(c, self.cfg, z) for c, z in zip(clouds, grounds)]
        coords, feats = collate_voxels([(c, f) for _, c, f in prepared])
        batch = {"coords": coords.to(self.device), "feats": feats.to(self.device), "batch_size": len(clouds)}
        if self.uses_footprints and rings is not None:
            fp = collate_footprints([None if r is None else footprint_to_unit(_ccw(r), n)
                                     for r, (n, _, _) in zip(rings, prepared)])
            if fp is not None:
                batch["fp_feats"], batch["fp_mask"] = fp[0].to(self.device), fp[1].to(self.device)
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=self.device.type == "cuda"):
            memory, mask = self.model.encode(batch)
        gt = np.array([-1 if z is None else g.num0 + g.quantize("z", (z - n.center[2]) / n.scale)
                       for z, (n, _, _) in zip(grounds, prepared)])
        cands = generate(self.model, memory.float(), mask, strategy, gt if (gt >= 0).any() else None)
        rings = rings if rings is not None else [None] * len(clouds)
        preds = [self._choose(c, toks, n, z, refine, heights)
                 for c, toks, (n, _, _), z in zip(clouds, cands, prepared, grounds)]
        if roof_fit:
            preds = [self._roof_fit(p, c, r, z, roof_fit_parts) for p, c, r, z in zip(preds, clouds, rings, grounds)]
        return preds

    def _roof_fit(self, pred: Prediction, cloud, ring, ground, max_parts: int) -> Prediction:
        """``pred`` with the fitted roofs in place of its program where they fit the points better."""
        from dataclasses import replace

        from arcpro_geo.refine.outline_fit import choose_program

        pts = subsample(np.asarray(cloud, dtype=np.float64), self.cfg.max_points)
        got = choose_program(pred.program, pts, None if ring is None else np.asarray(ring, dtype=np.float64),
                             ground, max_parts)
        if got.source == "model":
            return replace(pred, roof_choice=got.to_dict())
        fit = fit_error(got.program, pts) if np.isfinite(pred.fit) else pred.fit
        return replace(pred, program=got.program, fit=fit, repairs=(), source=got.source, roof_choice=got.to_dict())

    def _choose(self, cloud, token_lists, norm: Normalization, ground, refine: bool,
                heights: bool = False) -> Prediction:
        thr = SNAP_BINS * self.grammar.bin_width("x")
        pts = subsample(np.asarray(cloud, dtype=np.float64), self.cfg.max_points)
        decoded = [repair_program_report(decode(t, self.grammar), DEFAULT_TOLERANCE) for t in token_lists]
        units = [_snap(u, thr) for u, _ in decoded]
        repaired = [self._to_world(u, norm, ground) for u in units]
        worlds = [w for w, _ in repaired]
        fits = [float("nan")]
        best = 0
        tree = None
        if len(worlds) > 1 or refine or heights:
            tree = cKDTree(pts)
            fits = [fit_error(w, pts, tree=tree) for w in worlds]
            best = int(np.argmin(fits))
        program, refined = worlds[best], False
        if refine:
            from .refine_fit import refine_program

            r = refine_program(units[best], norm.points_to_unit(pts))
            if r is not None:
                cand = self._to_world(r, norm, ground)[0]
                f = fit_error(cand, pts, tree=tree)
                if f < fits[best]:
                    program, refined, fits[best] = cand, True, f
        refit = False
        if heights:
            from arcpro_geo.refine.heights import refit_heights

            got = refit_heights(program, pts)
            if got.changed:
                try:
                    check_program(got.program)
                    f = fit_error(got.program, pts, tree=tree)
                except ProgramError:
                    f = float("inf")
                if f < fits[best]:
                    program, refit, fits[best] = got.program, True, f
        return Prediction(program, units[best], norm, fits[best], len(worlds), refined,
                          decoded[best][1] + repaired[best][1], refit)

    @staticmethod
    def _to_world(unit: Program, norm: Normalization, ground) -> tuple[Program, tuple[Repair, ...]]:
        w = norm.program_from_unit(unit)
        if ground is not None:
            w = _with_ground(w, float(ground))
        return repair_program_report(w, DEFAULT_TOLERANCE)
