"""The run directory's own files: ``programs.jsonl`` and ``report.json`` (docs/formats.md), written
atomically (a temporary file in the same folder, then ``os.replace``), and the printed summary."""
from __future__ import annotations

import datetime
import json
import os
import platform
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Iterable, Mapping

from .results import STATUSES, BuildingResult

PROGRAMS = "programs.jsonl"
REPORT = "report.json"
SUMMARY_FAILURES = 10  # failed buildings listed by name in the printed summary
PER_BUILDING_STAGES = ("predict", "ground_prior", "footprint_prior", "height_refit", "compile", "fit", "roof_fit",
                       "fallback")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` to a temporary file beside ``path`` and move it into place. The file gets
    the permissions of any newly created file (0666 less the umask), not mkstemp's private 0600."""
    return atomic_write_chunks(path, [text])


def atomic_write_chunks(path, chunks: Iterable[str]) -> Path:
    """:func:`atomic_write_text` of the concatenated ``chunks``, written as they come (the text is
    never held whole)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            for chunk in chunks:
                f.write(chunk)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def program_line(r: BuildingResult, footprint_wkt: str | None, crs: str | None, model_id: str | None,
                 footprint_attributes: Mapping | None = None) -> dict:
    """One ``programs.jsonl`` object (the keys of docs/formats.md, then the run's extras)."""
    extra = {"footprint_attributes": dict(footprint_attributes)} if footprint_attributes else {}
    return {"id": r.id, "verdict": r.status, "reason": r.reason, "program": r.program,
            "fit_rmse": r.fit_rmse, "fit_p90": r.fit_p90, "footprint_wkt": footprint_wkt, "crs": crs,
            "model_id": model_id if r.program is not None else None, "tile": r.tile,
            "stage": r.stage, "message": r.message, "n_points": r.n_points, "fallback": r.fallback,
            "source": r.source,
            "repairs": [dict(x) for x in r.repairs], **extra}


def write_programs(path, results: Iterable[BuildingResult], footprint_wkt: Mapping[str, str | None],
                   crs: str | None, model_id: str | None,
                   footprint_attributes: Mapping[str, Mapping] | None = None) -> Path:
    """Write ``programs.jsonl``, one line per result, as the results come (``results`` may be a
    stream); ``footprint_wkt`` and ``footprint_attributes`` map ids to values (or are callables
    of the id)."""
    fa = footprint_attributes or {}
    wkt_of = footprint_wkt if callable(footprint_wkt) else footprint_wkt.get
    fa_of = fa if callable(fa) else fa.get
    lines = (json.dumps(program_line(r, wkt_of(r.id), crs, model_id, fa_of(r.id)), ensure_ascii=False,
                        sort_keys=False) + "\n" for r in results)
    return atomic_write_chunks(path, lines)


class RunTotals:
    """The report's per-run sums, added up one result at a time (what :func:`counts_of`,
    :func:`repair_counts`, :func:`source_counts`, :func:`failures` and :func:`stage_sums` give for
    the whole list, without holding it)."""

    def __init__(self):
        self.n = 0
        self.counts = {s: 0 for s in STATUSES}
        self.reasons: dict[str, dict[str, int]] = {}
        self._repairs: dict[str, int] = {}
        self.repaired_buildings = 0
        self._sources: dict[str, int] = {}
        self.failures: list[dict] = []
        self._stages = {s: 0.0 for s in PER_BUILDING_STAGES}

    def add(self, r: BuildingResult) -> BuildingResult:
        self.n += 1
        self.counts[r.status] += 1
        if r.reason:
            d = self.reasons.setdefault(r.status, {})
            d[r.reason] = d.get(r.reason, 0) + 1
        for rep in r.repairs:
            self._repairs[rep["kind"]] = self._repairs.get(rep["kind"], 0) + 1
        self.repaired_buildings += bool(r.repairs)
        if r.program is not None and r.source:
            self._sources[r.source] = self._sources.get(r.source, 0) + 1
        if r.status == "failed":
            self.failures += failures([r])
        for k, v in (r.timings_s or {}).items():
            self._stages[k] = self._stages.get(k, 0.0) + float(v)
        return r

    @property
    def repairs(self) -> dict[str, int]:
        return dict(sorted(self._repairs.items()))

    @property
    def sources(self) -> dict[str, int]:
        return dict(sorted(self._sources.items()))

    @property
    def stage_sums(self) -> dict[str, float]:
        return {k: round(v, 3) for k, v in self._stages.items()}


def counts_of(results: Iterable[BuildingResult]) -> tuple[dict[str, int], dict[str, dict[str, int]]]:
    counts = {s: 0 for s in STATUSES}
    reasons: dict[str, dict[str, int]] = {}
    for r in results:
        counts[r.status] += 1
        if r.reason:
            d = reasons.setdefault(r.status, {})
            d[r.reason] = d.get(r.reason, 0) + 1
    return counts, reasons


def repair_counts(results: Iterable[BuildingResult]) -> dict[str, int]:
    """Repair kind -> how many times the program repair did it, over all buildings."""
    out: dict[str, int] = {}
    for r in results:
        for rep in r.repairs:
            out[rep["kind"]] = out.get(rep["kind"], 0) + 1
    return dict(sorted(out.items()))


def source_counts(results: Iterable[BuildingResult]) -> dict[str, int]:
    """Where the programs came from: ``model``, ``roof_fit`` (the fitted candidate) or ``lod1``."""
    out: dict[str, int] = {}
    for r in results:
        if r.program is not None and r.source:
            out[r.source] = out.get(r.source, 0) + 1
    return dict(sorted(out.items()))


def failures(results: Iterable[BuildingResult]) -> list[dict]:
    """The failed buildings: id, reason, stage, message and whether a LOD1 fallback was written."""
    return [{"id": r.id, "reason": r.reason, "stage": r.stage, "message": r.message, "fallback": r.fallback}
            for r in results if r.status == "failed"]


def stage_sums(results: Iterable[BuildingResult]) -> dict[str, float]:
    out = {s: 0.0 for s in PER_BUILDING_STAGES}
    for r in results:
        for k, v in (r.timings_s or {}).items():
            out[k] = out.get(k, 0.0) + float(v)
    return {k: round(v, 3) for k, v in out.items()}


def versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    for dist in ("arcpro-geo", "numpy", "torch", "shapely", "manifold3d", "trimesh", "laspy", "pyproj",
                 "pyogrio", "distributed", "usd-core"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def now_iso() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def summary_text(report: dict) -> str:
    c = report["counts"]
    lines = [f"{sum(c.values())} buildings: " + ", ".join(f"{c[s]} {s}" for s in STATUSES)]
    for status, reasons in report.get("reasons", {}).items():
        lines.append(f"  {status}: " + ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())))
    fails = report.get("failures", [])
    for f in fails[:SUMMARY_FAILURES]:
        lines.append(f"  failed {f['id']} ({f['reason']}, {f['stage']}): {f['message']}")
    if len(fails) > SUMMARY_FAILURES:
        lines.append(f"  ... and {len(fails) - SUMMARY_FAILURES} more failed buildings (report.json 'failures')")
    sources = report.get("sources", {})
    if sources:
        lines.append("programs from: " + ", ".join(f"{k} {v}" for k, v in sources.items()))
    repairs = report.get("repairs", {})
    if repairs:
        n = report.get("repaired_buildings", 0)
        lines.append(f"repairs of predicted programs ({n} buildings): " + ", ".join(f"{k} {v}" for k, v in repairs.items()))
    wall = report["timings_s"]["wall"]
    lines.append("time per stage (s): " + ", ".join(f"{k} {v:.1f}" for k, v in wall.items()))
    bsum = report["timings_s"]["per_building_sum"]
    lines.append("  summed over buildings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in bsum.items() if v))
    lines.append(f"outputs in {report['run_dir']}: " + ", ".join(sorted(report.get("outputs", {}))))
    return "\n".join(lines)
