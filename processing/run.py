"""``run_job``: the city batch job, from validated options to a finished run directory.

1. check everything that can be checked before reading points: options (``RunOptions``), the
   model checkpoint, the point headers, CRSs and footprints (``TilingPlan.prepare``);
2. open the run manifest (resume: buildings already recorded are not redone);
3. stream the points (in groups of tiles, docs/tiling.md), gather the pending buildings into
   batches by point count, run them on the engine, record every result in the manifest as it
   streams back;
4. record the skipped buildings (rejected footprints, no points, too few points);
5. write ``programs.jsonl``, the chosen export formats and, last, ``report.json``.

The driver holds no building's model or result beyond the one in hand: each result is recorded in
the manifest with its compiled mesh as it streams back, and ``programs.jsonl``, the report's sums
and the exports read them back from there one building at a time, in footprint order (memory flat
in city size, docs/performance.md "Memory").

An interrupted run (Ctrl-C, kill -9, a crash) leaves a consistent manifest; the same command
continues it, and the finished directory is identical to that of an uninterrupted run.
"""
from __future__ import annotations

import logging
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from .engine import make_engine
from .manifest import RunManifest
from .modelpass import PassOptions, tile_name
from .options import RunOptions
from .predictor import PredictorSpec, resolve_spec
from .progress import Progress
from .report import PROGRAMS, REPORT, RunTotals, atomic_write_text, now_iso, versions, write_programs
from .results import BuildingResult
from .tags import tags_result

log = logging.getLogger(__name__)

#: footprint attributes carried into programs.jsonl and the outputs (OpenStreetMap's priors)
PRIOR_PREFIX = "osm_"


@dataclass(frozen=True)
class RunOutcome:
    run_dir: Path
    counts: dict
    report: dict | None  # None when interrupted
    interrupted: bool = False

    @property
    def exit_code(self) -> int:
        if self.interrupted:
            return 130
        return 1 if self.counts.get("failed", 0) else 0


def _batches(tiles, batch_points: int, done: set[str], batch_buildings: int | None = None) -> Iterator[list]:
    """Buildings gathered into batches of about ``batch_points`` points (at least one each) and at
    most ``batch_buildings`` buildings (None: no limit).

    Batch boundaries are laid over the whole stream, done buildings included, so a resumed run
    forms exactly the batches of an uninterrupted one (a batched decoder's floating-point sums
    depend on the batch's padding); batches whose buildings are all done are not run."""
    batch, n = [], 0
    for t in tiles:
        batch.append(t)
        n += t.n_points
        if n >= batch_points or (batch_buildings is not None and len(batch) >= batch_buildings):
            if any(b.id not in done for b in batch):
                yield batch
            batch, n = [], 0
    if batch and any(b.id not in done for b in batch):
        yield batch


def _skipped_from_tiling(stats) -> BuildingResult:
    stage = "footprints" if stats.status == "rejected" else "tiling"
    reason = "footprint_rejected" if stats.status == "rejected" else (stats.reason or stats.status)
    msg = stats.message if stats.status != "rejected" else f"{stats.reason}: {stats.message}"
    return BuildingResult(id=stats.id, status="skipped", reason=reason, stage=stage, message=msg,
                          tile=None if stats.tile is None else tile_name(stats.tile), n_points=stats.n_points)


@dataclass(frozen=True)
class Prepared:
    spec: PredictorSpec
    plan: object  # arcpro_geo.tiling.TilingPlan
    elapsed_s: float


def prepare(opts: RunOptions) -> Prepared:
    """Model spec and tiling plan: every configuration and input check, no point data read."""
    t0 = time.perf_counter()
    spec = resolve_spec(opts.model, opts.device, opts.decoding, opts.beam_size, opts.seed, opts.candidates, opts.refine)
    from arcpro_geo.tiling import TilingPlan

    tiling = opts.tiling_options()
    footprints = opts.footprints
    if opts.auto_footprints:
        footprints = _auto_footprints(opts, tiling)
        tiling = tiling.replace(id_field="id", layer=None, footprints_crs=None)
    plan = TilingPlan.prepare(list(opts.points), footprints, tiling)
    return Prepared(spec, plan, time.perf_counter() - t0)


def _auto_footprints(opts: RunOptions, tiling) -> str:
    """``--footprints auto``: footprints derived from the cloud into the run directory (kept there
    for a resume: the same cloud and options give the same file)."""
    from arcpro_geo.tiling.autofoot import derive_footprints

    from .options import AUTO_FOOTPRINTS_FILE

    out = Path(opts.out)
    path = out / AUTO_FOOTPRINTS_FILE
    from .manifest import MANIFEST_NAME

    if path.is_file() and (out / MANIFEST_NAME).exists():  # a resumed run keeps the footprints it started with
        return str(path)
    out.mkdir(parents=True, exist_ok=True)
    got = derive_footprints(list(opts.points), path, tiling)
    if got.n == 0:
        from arcpro_geo.tiling import FootprintFileError

        raise FootprintFileError(f"--footprints auto found no building in {', '.join(opts.points)} ({got.method}); "
                                 "pass a footprint file", str(path))
    if not opts.quiet:
        print(f"footprints: {got.n} derived from the cloud ({got.method}) -> {path}", file=sys.stderr)
    return str(path)


def _footprint_order(plan) -> list[str]:
    items = [(f.index, f.id) for f in plan.footprints] + [(r.index, r.id) for r in plan.footprint_set.rejected]
    return [i for _, i in sorted(items)]


def run_job(opts: RunOptions, *, show_progress: bool | None = None, prepared: "Prepared | None" = None) -> RunOutcome:
    t_start, started_at = time.perf_counter(), now_iso()
    wall: dict[str, float] = {}
    prepared = prepared or prepare(opts)
    spec, plan = prepared.spec, prepared.plan
    wall["prepare"] = prepared.elapsed_s
    out = Path(opts.out)
    order = _footprint_order(plan)
    manifest = RunManifest.open(out, opts.config_hash(spec.model_hash), order)
    progress = Progress(enabled=not opts.quiet if show_progress is None else show_progress, mode=opts.progress)
    try:
        done = manifest.done_ids()
        resumed = bool(done)
        progress.event("start", run_dir=str(out), footprints=len(order), recorded=len(done),
                       pending=sum(1 for f in plan.footprints if f.id not in done))
        recorded = set(done)  # the tiling summary lists the rejected footprints again: record them once
        for r in plan.footprint_set.rejected:
            if r.id not in done:
                from arcpro_geo.tiling import FootprintStats

                manifest.record(_skipped_from_tiling(FootprintStats(r.id, r.index, None, "rejected", r.reason,
                                                                    r.message, None)))
                recorded.add(r.id)
        pending = [f.id for f in plan.footprints if f.id not in done]
        t0 = time.perf_counter()
        if pending:
            interrupted = _model_pass(opts, spec, plan, manifest, recorded, pending, progress)
            if interrupted:
                counts = manifest.counts()
                progress.event("interrupted", recorded=sum(counts.values()), footprints=len(order))
                print(f"interrupted: {sum(counts.values())} of {len(order)} buildings recorded in {manifest.path}; "
                      "rerun the same command to resume", file=sys.stderr)
                return RunOutcome(out, counts, None, interrupted=True)
        wall["tiling_and_model_pass"] = time.perf_counter() - t0
        report = _finish(opts, spec, plan, out, manifest, wall, t_start, started_at, resumed)
    finally:
        manifest.close()
        progress.close()
    progress.event("finished", counts=report["counts"], outputs=report["outputs"], report=str(out / REPORT))
    return RunOutcome(out, report["counts"], report)


def _model_pass(opts, spec: PredictorSpec, plan, manifest, done: set[str], pending: list[str], progress) -> bool:
    """Stream, batch, run and record (each compiled model goes into the manifest with its result,
    and is dropped here); True when interrupted by Ctrl-C."""
    engine = make_engine(spec, PassOptions.from_run(opts), opts.workers, opts.scheduler)
    bar = progress.bar("buildings", total=len(pending), unit="bldg")
    points_bar = progress.bar("reading points", total=None, unit="pt")
    try:
        tiles = plan.iter_building_tiles(progress=points_bar.absolute)
        for _, results in engine.map(_batches(tiles, opts.batch_points, done, opts.batch_buildings)):
            for r in results:
                if r.id not in done:
                    manifest.record(r)
                    bar.update(1)  # per building: a reader of the JSON stream sees each one recorded
        summary = plan.summary
        by_id = {f.id: f for f in plan.footprints}
        unseen = []  # (result, footprint, ground z) of the buildings the cloud does not show
        for s in summary.footprints:
            if s.status != "ok" and s.id not in done:
                r = _skipped_from_tiling(s)
                if s.id in by_id and s.status in ("no_points", "too_few_points"):
                    if opts.footprint_tags:
                        r = tags_result(r, by_id[s.id], s.ground_z)  # the OSM tags' model, where they give a height
                    if r.status == "skipped" and opts.neighbour_heights:
                        unseen.append((r, by_id[s.id], s.ground_z))
                        continue
                manifest.record(r)
                bar.update(1)
        for r in _from_neighbours(unseen, plan.footprints, manifest, opts.neighbour_m):
            manifest.record(r)
            bar.update(1)
        engine.close()
        return False
    except KeyboardInterrupt:
        engine.close(cancel=True)
        return True
    except BaseException:  # the machinery stopped the run (a broken batch, a dead worker, a full disk)
        engine.close(cancel=True)
        raise


def _from_neighbours(unseen, footprints, manifest, distance_m: float) -> list:
    """The results of ``unseen`` ((skipped result, footprint, ground z)), each modelled from the
    modelled buildings within ``distance_m`` of its footprint where there are any
    (processing/neighbours.py). The neighbours' programs are read back from the manifest (one pass,
    only those needed)."""
    if not unseen:
        return []
    from .neighbours import neighbour_ids, neighbours_result, roof_height

    near = neighbour_ids(footprints, [f.id for _, f, _ in unseen], distance_m)
    wanted = {i for ids in near.values() for i in ids}
    area = {f.id: f.polygon.area for f in footprints}
    known: dict[str, tuple[float, float | None, int, float]] = {}
    for r in manifest.results():
        if (r.id in wanted and r.program is not None and r.status in ("ok", "degraded") and r.n_points
                and r.source not in ("neighbours", "osm_tags")):
            known[r.id] = (float(r.program["ground_z"]), roof_height(r.program), int(r.n_points), area[r.id])
    return [neighbours_result(r, f, g, [known[i] for i in near[f.id] if i in known]) for r, f, g in unseen]


def _outputs(opts, out: Path, manifest=None) -> dict[str, str]:
    """Export formats via the exporters, written into a temporary folder and moved into place.
    The records stream from ``programs.jsonl`` in footprint order; their models are the meshes the
    pass compiled, read back from the manifest one building at a time (a building whose mesh is
    not there, e.g. one recorded by an older version of the run, is compiled from its program)."""
    from arcpro_geo.export import write_outputs
    from arcpro_geo.export.run_dir import iter_run

    records, meta = iter_run(out, models=manifest.mesh if manifest is not None else None)
    tmp = Path(tempfile.mkdtemp(prefix=".export-", dir=out))
    try:
        written = write_outputs(records, meta, tmp, list(opts.formats))
        for entry in sorted(tmp.iterdir()):
            dest = out / entry.name
            if dest.is_dir() and entry.is_dir():
                shutil.rmtree(dest)
            os.replace(entry, dest)
        return {name: str(out / Path(p).relative_to(tmp)) for name, p in written.items()}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _finish(opts, spec, plan, out: Path, manifest, wall, t_start, started_at, resumed) -> dict:
    """``programs.jsonl`` and the report's sums in one pass over the manifest's results, then the
    exports (another pass, over ``programs.jsonl`` and the stored meshes)."""
    import shapely

    t0 = time.perf_counter()
    by_id = {f.id: f for f in plan.footprints}

    def wkt(i):
        f = by_id.get(i)
        return None if f is None else shapely.to_wkt(f.polygon, rounding_precision=-1)

    def priors(i):
        f = by_id.get(i)
        return None if f is None else {k: v for k, v in f.attributes.items() if k.startswith(PRIOR_PREFIX) and v is not None}

    totals = RunTotals()
    write_programs(out / PROGRAMS, (totals.add(r) for r in manifest.results()), wkt, plan.crs, spec.model_id, priors)
    wall["programs"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    report = {
        "title": out.name, "run_dir": str(out), "crs": plan.crs, "counts": totals.counts, "reasons": totals.reasons,
        "n_footprints": totals.n, "failures": totals.failures, "repairs": totals.repairs,
        "repaired_buildings": totals.repaired_buildings, "sources": totals.sources,
        "model_id": spec.model_id,
        "model": {"id": spec.model_id, "hash": spec.model_hash, "path": spec.path, "decoding": spec.decoding},
        "seed": opts.seed, "config": opts.to_dict(), "config_hash": opts.config_hash(spec.model_hash),
        "versions": versions(), "engine": {"workers": opts.workers, "scheduler": opts.scheduler},
        "resumed": resumed, "started_at": started_at,
    }
    stats = getattr(plan, "pass_stats", None)
    if stats is not None:  # how this run's tiling pass went in groups (none when every building was done)
        report["tiling"] = {"group_points": stats.group_points, "groups": len(stats.groups),
                            "footprints_per_group": list(stats.groups), "peak_points_held": stats.peak_points_held,
                            "points_read_again": stats.n_points_reread}
    report["outputs"] = _outputs(opts, out, manifest)
    wall["export"] = time.perf_counter() - t0
    wall["total"] = time.perf_counter() - t_start
    report["timings_s"] = {"wall": {k: round(v, 3) for k, v in wall.items()}, "per_building_sum": totals.stage_sums}
    report["finished_at"] = now_iso()
    atomic_write_text(out / REPORT, _json(report))
    return report


def _json(d) -> str:
    import json

    return json.dumps(d, indent=2, sort_keys=False) + "\n"
