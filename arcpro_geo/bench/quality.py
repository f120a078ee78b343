"""``arcpro bench quality``: the paper's Table 2 on one dataset, one row per method (and group).

Every method runs on the same cases (:mod:`bench_data`); each output is scored against the
case's reference with :func:`score_building` (HD linear and squared, Chamfer, #V/#F/#P, fit) or,
without a reference (AHN3), by its counts and fit to the points only. The Light Field Distance
is the costly column (a descriptor is ~0.1-0.6 s), so it is computed for the first
``lfd_limit`` cases only, and the table says on how many (``n_lfd``). Synthetic sets add the
structure columns: layer-count accuracy, vertex-count error and the predicted root vertex
count #n (the supplement's Table 3).
"""
from __future__ import annotations

import math
import platform
import os
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Sequence

import numpy as np

from arcpro_geo.bench.cases import BenchCase, DatasetSpec, load_cases
from arcpro_geo.bench.methods import (ARCPRO_METHODS, EXTRUSION_METHODS, Prediction, check_method,
                                     extrusion_stats, program_stats, run_method)

SCORE_FIELDS = ("n_vertices", "n_faces", "n_planes", "hd_m", "hd_unit", "hd_sq_unit", "chamfer_l1_unit",
                "lfd", "fit_rmse_m", "fit_p90_m", "hd_open_unit", "chamfer_open_unit")


@dataclass(frozen=True)
class QualitySettings:
    samples: int = 5000        # surface samples per mesh for HD / Chamfer
    lfd_limit: int = 40        # LFD on the first this many cases (0: none)
    lfd_sets: int = 10         # LFD camera sets (the original's 10)
    batch_size: int = 32       # buildings per model batch
    best_of: int = 8           # K of the best-of-K methods
    seed: int = 0              # sampling protocol and distance-sampling seed
    scale_by: str = "input"    # unit-cube scale of HD: the input points' ("input") or the reference's

    def __post_init__(self):
        if self.scale_by not in ("input", "reference"):
            raise ValueError(f"scale_by must be 'input' or 'reference', got {self.scale_by!r}")


@dataclass(frozen=True)
class QualityResult:
    dataset: DatasetSpec
    methods: tuple[str, ...]
    settings: QualitySettings
    records: tuple[dict, ...]          # one per (case, method)
    rows: tuple[dict, ...]             # one per (method, group), the table
    model: dict | None                 # checkpoint description (None: no model method ran)
    skipped: dict = field(default_factory=dict)   # method -> why it could not run
    environment: dict = field(default_factory=dict)
    seconds: float = 0.0
    command: str | None = None         # the command line that reproduces this result

    def to_json(self) -> dict:
        return {"kind": "quality", "command": self.command, "dataset": asdict(self.dataset), "methods": list(self.methods),
                "settings": asdict(self.settings), "model": self.model, "environment": self.environment,
                "seconds": self.seconds, "skipped_methods": dict(self.skipped), "rows": list(self.rows), "records": list(self.records)}


VERSIONED = ("arcpro-geo", "numpy", "scipy", "shapely", "trimesh", "manifold3d", "torch", "open3d-cpu")


def environment() -> dict:
    """Machine and package versions (read from the installed metadata: no import, no torch)."""
    from importlib.metadata import PackageNotFoundError, version

    def ver(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    return {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "versions": {n: ver(n) for n in VERSIONED},
            "load_average_1m": round(os.getloadavg()[0], 2)}  # timings depend on what else ran


def score_case(case: BenchCase, method: str, pred: Prediction, settings: QualitySettings,
               ref_lfd=None) -> dict:
    """One record: every column for one method on one case (score fields None on failure)."""
    from arcpro_geo.metrics.evaluate import score_building
    from arcpro_geo.metrics.fit import point_fit
    from arcpro_geo.metrics.lfd import descriptor_distance, light_field_descriptor
    from arcpro_geo.metrics.mesh import mesh_counts

    rec = {"id": case.id, "group": case.group, "method": method, "ok": pred.mesh is not None,
           "error": pred.error, "seconds": pred.seconds, "n_points": len(case.points_m)}
    rec.update({f: None for f in SCORE_FIELDS})
    if pred.mesh is not None:
        if case.reference is not None:
            scale = case.reference_scale if settings.scale_by == "reference" else case.scale
            s = score_building(pred.mesh, case.reference, case.points_m, scale,
                               samples=settings.samples, seed=settings.seed, with_lfd=False)
            rec.update({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(s).items()})
            if case.neighbours is not None:  # the same with the party walls left out of both surfaces
                o = s if case.neighbours.is_empty else score_building(
                    pred.mesh, case.reference, case.points_m, scale, samples=settings.samples, seed=settings.seed,
                    with_lfd=False, neighbours=case.neighbours)
                rec.update(hd_open_unit=o.hd_unit, chamfer_open_unit=o.chamfer_l1_unit)
            if ref_lfd is not None:
                rec["lfd"] = descriptor_distance(light_field_descriptor(pred.mesh, n_sets=settings.lfd_sets), ref_lfd)
        else:
            c, fit = mesh_counts(pred.mesh), point_fit(case.points_m, pred.mesh)
            rec.update(n_vertices=c.n_vertices, n_faces=c.n_faces, n_planes=c.n_planes,
                       fit_rmse_m=fit.rmse_m, fit_p90_m=fit.p90_m)
    if case.truth is not None:
        stats = program_stats(pred.program) if method in ARCPRO_METHODS else (
            extrusion_stats(pred.mesh) if method in EXTRUSION_METHODS else program_stats(None))
        rec.update(stats)
        truth = program_stats(case.truth)
        rec.update({f"true_{k}": v for k, v in truth.items()})
    return rec


def _mean(values) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def summarise_records(records: Sequence[dict], method: str, group: str) -> dict:
    """One table row: n and R_s over all buildings, means over the successful ones; LFD over
    the successful ones that have it (``n_lfd``); layer accuracy over all buildings (a failure
    counts as wrong)."""
    rs = [r for r in records if r["method"] == method and (group == "all" or r["group"] == group)]
    if not rs:
        raise ValueError(f"no records for method {method} group {group}")
    ok = [r for r in rs if r["ok"]]
    row = {"method": method, "group": group, "n": len(rs), "n_ok": len(ok), "success_rate": len(ok) / len(rs)}
    for f in SCORE_FIELDS:
        row[f] = _mean(r.get(f) for r in ok)  # records written before a field was measured lack it
    hd = [r["hd_unit"] for r in ok if r["hd_unit"] is not None]
    row["hd_unit_median"] = float(np.median(hd)) if hd else None
    row["n_lfd"] = sum(r["lfd"] is not None for r in ok)
    row["seconds_per_building"] = float(np.mean([r["seconds"] for r in rs]))
    if "true_n_layers" in rs[0]:
        known = [r for r in rs if r.get("n_layers") is not None or not r["ok"]]
        has = [r for r in ok if r.get("n_layers") is not None]
        row["layer_accuracy"] = (sum(r.get("n_layers") == r["true_n_layers"] for r in known) / len(known)
                                 if has else None)
        row["vertex_error"] = _mean(abs(r["n_contour_vertices"] - r["true_n_contour_vertices"]) for r in has) if has else None
        row["root_vertices"] = _mean(r["root_vertices"] for r in has) if has else None
        row["true_root_vertices"] = _mean(r["true_root_vertices"] for r in rs)
    return row


def table_rows(records: Sequence[dict], methods: Sequence[str]) -> list[dict]:
    """Rows per method: one per group (in order of appearance) when there are several, then all."""
    groups = list(dict.fromkeys(r["group"] for r in records))
    rows = []
    for m in methods:
        if len(groups) > 1:
            rows.extend(summarise_records(records, m, g) for g in groups)
        rows.append(summarise_records(records, m, "all"))
    return rows


def run_quality(dataset: str, methods: Sequence[str], predictor=None, model_info: dict | None = None,
                limit: int | None = None, settings: QualitySettings = QualitySettings(),
                cases: Sequence[BenchCase] | None = None, spec: DatasetSpec | None = None,
                log: Callable[[str], None] | None = None, data_root=None, command: str | None = None) -> QualityResult:
    """Run and score ``methods`` on ``dataset`` (or on given ``cases`` with their ``spec``)."""
    from arcpro_geo.metrics.lfd import light_field_descriptor

    t0 = time.perf_counter()
    say = log or (lambda _msg: None)
    if not cases and cases is not None:
        raise ValueError("no cases to benchmark")
    if cases is None:
        cases, spec = load_cases(dataset, limit=limit, seed=settings.seed, data_root=data_root)
    say(f"{spec.name}: {len(cases)} buildings")
    ref_lfd = {}
    n_lfd = min(settings.lfd_limit, len(cases))
    for c in cases[:n_lfd]:
        if c.reference is not None:
            ref_lfd[c.id] = light_field_descriptor(c.reference, n_sets=settings.lfd_sets)
    skipped = {m: why for m in methods if (why := check_method(m, predictor, cases[0], settings.best_of))}
    for m, why in skipped.items():
        say(f"  {m}: skipped ({why})")
    methods = [m for m in methods if m not in skipped]
    if not methods:
        raise ValueError(f"no method can run: {skipped}")
    records = []
    for m in methods:
        tm = time.perf_counter()
        preds = run_method(m, cases, predictor, settings.batch_size, settings.best_of)
        for i, (c, p) in enumerate(zip(cases, preds)):
            records.append(score_case(c, m, p, settings, ref_lfd.get(c.id) if i < n_lfd else None))
        ok = sum(p.mesh is not None for p in preds)
        say(f"  {m}: {ok}/{len(preds)} ok, {time.perf_counter() - tm:.1f} s")
    rows = table_rows(records, methods)
    uses_model = any(m in ARCPRO_METHODS for m in methods)
    return QualityResult(spec, tuple(methods), settings, tuple(records), tuple(rows),
                         model_info if uses_model else None, skipped, environment(), time.perf_counter() - t0,
                         command)


def quality_command(dataset: str, methods: Sequence[str], limit: int | None, settings: QualitySettings,
                    model_path: str | None = None) -> str:
    """The ``arcpro bench quality`` line that reproduces a result, every setting spelled out."""
    parts = ["arcpro bench quality", f"--dataset {dataset}"]
    if limit is not None:
        parts.append(f"--limit {limit}")
    parts += [f"--methods {','.join(methods)}", f"--seed {settings.seed}", f"--samples {settings.samples}",
              f"--lfd-limit {settings.lfd_limit}", f"--candidates {settings.best_of}"]
    if model_path is not None:
        parts.append(f"--model {model_path}")
    return " ".join(parts)

