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
PER_BUILDING_STAGES = ("predict", "ground_prior", "footprint_prior", "compile", "fit", "roof_fit", "fallback")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` to a temporary file beside ``path`` and move it into place. The file gets
    the permissions of any newly created file (0666 less the umask), not mkstemp's private 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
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
    fa = footprint_attributes or {}
    lines = [json.dumps(program_line(r, footprint_wkt.get(r.id), crs, model_id, fa.get(r.id)), ensure_ascii=False,
                        sort_keys=False) for r in results]
    return atomic_write_text(path, "\n".join(lines) + ("\n" if lines else ""))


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
