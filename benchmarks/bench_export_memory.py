"""What the run's finishing steps hold per building: the results list, the compiled models, and each
exporter's own document, measured on a finished run directory.

    .venv/bin/python benchmarks/bench_export_memory.py RUN_DIR [RUN_DIR ...] [--formats cityjson usd gpkg] \
        [-o docs/bench/export_memory.json]

For each run directory, in one process per measurement (so one measurement's garbage is not the
next one's): the Python heap (tracemalloc: what stays allocated, and the peak) and the process's
RSS growth (psutil; it sees what tracemalloc does not: pxr's and GDAL's native memory) of

* ``results``: ``list(manifest.results())``, what the driver listed for programs.jsonl and the report;
* ``records``: ``load_run`` (every program compiled, the models in a list: what the driver's
  ``models`` dict and the export's record list held together);
* ``export:<format>``: writing one format from those records (the heap peak during the write,
  above the records themselves);
* ``stream:<format>`` (where this checkout streams, ``export.run_dir.iter_run``): writing one
  format from the run directory's record stream, models from the manifest's stored meshes.

Divide by the buildings for the per-building cost; two city sizes give the slope. Run it with
another checkout's interpreter (``before/.venv/bin/python benchmarks/...``) for the code before a
change.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import gc, json, sys, tempfile, tracemalloc, psutil
from pathlib import Path
run_dir, what = Path(sys.argv[1]), sys.argv[2]
proc = psutil.Process()
import arcpro_geo.export, arcpro_geo.export.write, arcpro_geo.export.run_dir  # imports before the baseline
fmt = what.split(":", 1)[1] if ":" in what else None
if fmt:
    import importlib
    from arcpro_geo.export.write import FORMATS
    importlib.import_module("arcpro_geo.export." + FORMATS[fmt][0])
    import geopandas, pyogrio  # noqa: F401  (the index writers' libraries)
gc.collect()
rss0 = proc.memory_info().rss
tracemalloc.start()
out = {"what": what}
held = None
if what == "results":
    from arcpro_geo.processing.manifest import RunManifest
    import sqlite3
    h = sqlite3.connect(run_dir / "manifest.sqlite").execute("select value from meta where key='config_hash'").fetchone()[0]
    m = RunManifest.open(run_dir, h)
    held = list(m.results())
    out["n"] = len(held)
elif what == "records" or what.startswith("export:"):
    from arcpro_geo.export.run_dir import load_run
    held, meta = load_run(run_dir)
    out["n"] = len(held)
    if fmt:
        gc.collect()
        cur0 = tracemalloc.get_traced_memory()[0]
        rss1 = proc.memory_info().rss
        tracemalloc.reset_peak()
        with tempfile.TemporaryDirectory() as tmp:
            arcpro_geo.export.write_outputs(held, meta, tmp, fmt)
        out["peak_above_records_mb"] = round((tracemalloc.get_traced_memory()[1] - cur0) / 2**20, 2)
        out["rss_growth_above_records_mb"] = round((proc.memory_info().rss - rss1) / 2**20, 2)
elif what.startswith("stream:"):
    from arcpro_geo.export.run_dir import iter_run
    from arcpro_geo.processing.manifest import RunManifest
    import sqlite3
    h = sqlite3.connect(run_dir / "manifest.sqlite").execute("select value from meta where key='config_hash'").fetchone()[0]
    m = RunManifest.open(run_dir, h)
    out["stored_meshes"] = m.n_meshes()
    records, meta = iter_run(run_dir, models=m.mesh)
    with tempfile.TemporaryDirectory() as tmp:
        arcpro_geo.export.write_outputs(records, meta, tmp, fmt)
    out["n"] = sum(1 for _ in records.lines())
cur, peak = tracemalloc.get_traced_memory()
out["heap_held_mb"] = round(cur / 2**20, 2)
out["heap_peak_mb"] = round(peak / 2**20, 2)
out["rss_growth_mb"] = round((proc.memory_info().rss - rss0) / 2**20, 2)
print(json.dumps(out))
"""


def measure(python: str, run_dir: Path, what: str) -> dict:
    p = subprocess.run([python, "-c", CHILD, str(run_dir), what], capture_output=True, text=True, cwd=run_dir.parent)
    if p.returncode:
        return {"what": what, "error": p.stderr.strip().splitlines()[-1] if p.stderr.strip() else str(p.returncode)}
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dirs", type=Path, nargs="+")
    ap.add_argument("--formats", nargs="+", default=["cityjson", "usd", "gpkg"])
    ap.add_argument("--python", default=sys.executable, help="interpreter of the checkout to measure")
    ap.add_argument("--label", default="current")
    ap.add_argument("--stream", action="store_true", help="also the streamed export (stream:<format>)")
    ap.add_argument("--only", nargs="+", default=None, metavar="WHAT",
                    help="only these measurements (results, records, export:<format>, stream:<format>)")
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()
    rows = []
    whats = ["results", "records", *(f"export:{f}" for f in args.formats)]
    if args.stream:
        whats += [f"stream:{f}" for f in args.formats]
    if args.only:
        whats = args.only
    for run_dir in args.run_dirs:
        for what in whats:
            r = measure(args.python, run_dir, what) | {"run_dir": str(run_dir), "code": args.label}
            n = r.get("n") or 1
            r["heap_held_kb_per_building"] = round(r.get("heap_held_mb", 0) * 1024 / n, 2)
            r["heap_peak_kb_per_building"] = round(r.get("heap_peak_mb", 0) * 1024 / n, 2)
            r["rss_growth_kb_per_building"] = round(r.get("rss_growth_mb", 0) * 1024 / n, 2)
            rows.append(r)
            print(json.dumps(r), flush=True)
    if args.out:
        from arcpro_geo.bench.quality import environment

        cmd = "python benchmarks/bench_export_memory.py " + " ".join(sys.argv[1:])
        old = json.loads(args.out.read_text()) if args.out.is_file() else {"kind": "export_memory", "rows": []}
        old["rows"] += rows
        old.setdefault("commands", []).append(cmd)
        old["command"] = old["commands"][0]  # the first; "commands" lists every invocation that added rows
        old.setdefault("environment", environment())
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(old, indent=1) + "\n")


if __name__ == "__main__":
    main()
