"""End-to-end ``arcpro run`` throughput (buildings/s) on a synthetic demo city, measured side by
side in one run: in-process (1 worker), a local pool of 2 workers, and Dask with 2 workers on a
loopback LocalCluster. Prints the ratios against the in-process run.

    .venv/bin/python benchmarks/bench_run.py                      # ~300 buildings
    .venv/bin/python benchmarks/bench_run.py --buildings 1090     # the paper's example city size
    .venv/bin/python benchmarks/bench_run.py --model PATH         # default: a tiny random model
    .venv/bin/python benchmarks/bench_run.py -o docs/bench/run_engines_300.json   # keep the result

Times include tiling, the model pass, compiling, the fit and writing programs.jsonl + CityJSON,
not the city synthesis; each engine starts from an empty run directory. The paper reports 1,090
buildings in ~37 s (29 buildings/s) on one RTX 4090.
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path


def _run(opts) -> float:
    from arcpro_geo.processing.run import run_job

    shutil.rmtree(opts.out, ignore_errors=True)
    t0 = time.perf_counter()
    outcome = run_job(opts, show_progress=False)
    dt = time.perf_counter() - t0
    return dt, outcome.counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--buildings", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default=None, help="checkpoint (default: a tiny random model)")
    ap.add_argument("--work", type=Path, default=None, help="working folder (default: a temporary one)")
    ap.add_argument("--engines", default="inprocess,pool2,dask2")
    ap.add_argument("--formats", default="cityjson", help="output formats of every run (default cityjson)")
    ap.add_argument("-o", "--out", type=Path, default=None, help="write the result (with its command) as JSON")
    args = ap.parse_args()

    from arcpro_geo.processing.options import RunOptions
    from arcpro_geo.processing.predictor import make_tiny_checkpoint
    from arcpro_geo.synth.city import make_demo_city

    work = args.work or Path(tempfile.mkdtemp(prefix="bench-run-"))
    t0 = time.perf_counter()
    city = make_demo_city(work / "city", n_buildings=args.buildings, seed=args.seed)
    print(f"city: {city.n_buildings} footprints, {city.n_points:,} points ({time.perf_counter() - t0:.1f} s to synthesise)")
    model = args.model or make_tiny_checkpoint(work / "tiny.safetensors")
    base = RunOptions(points=tuple(map(str, city.laz_paths)), footprints=str(city.footprints_path),
                      footprint_layer=city.footprints_layer, out=str(work / "run"), model=model,
                      formats=tuple(args.formats.split(",")), quiet=True)
    rows = []
    for engine in args.engines.split(","):
        if engine == "inprocess":
            rows.append(("in-process, 1 worker", *_run(base.replace(out=str(work / "run-1")))))
        elif engine == "pool2":
            rows.append(("process pool, 2 workers", *_run(base.replace(out=str(work / "run-pool"), workers=2))))
        elif engine == "dask2":
            from distributed import LocalCluster

            with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                              dashboard_address=None, silence_logs=40) as c:
                rows.append(("Dask LocalCluster, 2 workers",
                             *_run(base.replace(out=str(work / "run-dask"), scheduler=c.scheduler_address))))
    ref = rows[0][1]
    print(f"{'engine':32s} {'seconds':>8s} {'bldg/s':>8s} {'speed-up':>9s}  verdicts")
    for name, dt, counts in rows:
        n = sum(counts.values())
        print(f"{name:32s} {dt:8.1f} {n / dt:8.1f} {ref / dt:8.2f}x  {counts}")
    if args.out:
        import json
        import sys

        from arcpro_geo.bench.quality import environment
        from arcpro_geo.bench.report import describe_checkpoint

        result = {"kind": "run_engines", "command": "python benchmarks/bench_run.py " + " ".join(sys.argv[1:]),
                  "city": {"footprints": city.n_buildings, "points": city.n_points, "seed": args.seed},
                  "model": describe_checkpoint(args.model) if args.model else "tiny random (made by the script)",
                  "environment": environment(),
                  "rows": [{"engine": name, "seconds": dt, "buildings_per_s": sum(c.values()) / dt,
                            "speed_up": ref / dt, "verdicts": dict(c)} for name, dt, c in rows]}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
