"""Two fast paths of the model pass, each measured side by side with its plain path in one run.

    python benchmarks/bench_pass.py [--repeats 3] [-o docs/bench/pass_fast_paths.json]

1. ``model_skip_rmse_m``: the model pass (``processing.modelpass.run_batch``, the shipped model,
   batches of 20, the run's defaults otherwise) over Delft's 160 BGT buildings (dense AHN3), once
   asking the model for every building (``model_skip_rmse_m=0``) and once with the default 0.3 m;
   CPU seconds of the pass (process time), how many buildings the model was asked about, and
   whether every building's program, verdict and source came out the same.
2. The process pool's forkserver preload (``processing.engine.FORKSERVER_PRELOAD``): seconds from
   creating a 2-worker pool to both workers answering (each has imported torch and the model pass
   and loaded the model), with the preload off (``ARCPRO_FORKSERVER_PRELOAD=0``) and on, in
   alternating fresh processes (a forkserver is one per process), ``--repeats`` times each.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

POOL_PROBE = """
import os, time
def main():
    from arcpro_geo.processing.engine import PoolEngine
    from arcpro_geo.processing.modelpass import PassOptions
    from arcpro_geo.processing.predictor import resolve_spec
    spec = resolve_spec(None, "cpu", "greedy", 4, 0, 1, False)
    t0 = time.perf_counter()
    engine = PoolEngine(spec, PassOptions(), 2)
    pids = {f.result() for f in [engine.pool.submit(os.getpid) for _ in range(4)]}
    ready = time.perf_counter() - t0
    engine.close()
    print(ready, len(pids))
if __name__ == "__main__":
    main()
"""


def model_skip() -> dict:
    from arcpro_geo.bench.datasets import shared_data_root
    from arcpro_geo.processing import predictor as predictor_mod
    from arcpro_geo.processing.modelpass import PassOptions, run_batch
    from arcpro_geo.processing.predictor import resolve_spec
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    d = shared_data_root() / "delft"
    plan = TilingPlan.prepare([str(d / "ahn3_cropped_1.laz"), str(d / "ahn3_cropped_2.laz")], str(d / "bgt_pand.sqlite"),
                              TilingOptions(points_crs="EPSG:28992"))
    tiles = list(plan.iter_building_tiles())
    spec = resolve_spec(None, "cpu", "greedy", 4, 0, 1, False)
    asked: list[int] = []
    real = predictor_mod._Wrapped.predict_with_repairs

    def counting(self, points, ground_z=None, footprints=None):
        asked.extend(len(p) for p in points)
        return real(self, points, ground_z, footprints)

    predictor_mod._Wrapped.predict_with_repairs = counting
    run_batch(tiles[:2], spec, PassOptions())  # load the model and warm the imports outside the timing
    got = {}
    for skip in (0.0, 0.3):
        asked.clear()
        opts = PassOptions(roof_fit_parts=6, model_skip_rmse_m=skip)
        t0 = time.process_time()
        results = [r for i in range(0, len(tiles), 20) for r in run_batch(tiles[i:i + 20], spec, opts)]
        got[skip] = {"cpu_s": time.process_time() - t0, "asked": len(asked), "results": results}
    predictor_mod._Wrapped.predict_with_repairs = real
    same = sum((a.program, a.status, a.source) == (b.program, b.status, b.source)
               for a, b in zip(got[0.0]["results"], got[0.3]["results"]))
    return {"buildings": len(tiles), "identical_programs": int(same),
            **{f"skip_{k:g}": {"pass_cpu_s": round(v["cpu_s"], 2), "model_asked": v["asked"]} for k, v in got.items()},
            "cpu_ratio": round(got[0.0]["cpu_s"] / got[0.3]["cpu_s"], 3)}


def pool_start(repeats: int) -> dict:
    times = {"0": [], "1": []}
    for _ in range(repeats):
        for flag in ("0", "1"):
            env = dict(os.environ, ARCPRO_FORKSERVER_PRELOAD=flag)
            out = subprocess.run([sys.executable, "-c", POOL_PROBE], capture_output=True, text=True, env=env, check=True)
            times[flag].append(float(out.stdout.split()[0]))
    off, on = statistics.median(times["0"]), statistics.median(times["1"])
    return {"repeats": repeats, "ready_s_preload_off": times["0"], "ready_s_preload_on": times["1"],
            "median_off_s": round(off, 2), "median_on_s": round(on, 2), "ratio": round(off / on, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()
    from arcpro_geo.bench.quality import environment

    skip = model_skip()
    print(f"model pass on Delft, {skip['buildings']} buildings: model_skip_rmse_m 0: {skip['skip_0']['pass_cpu_s']} s "
          f"CPU, model asked {skip['skip_0']['model_asked']}; 0.3: {skip['skip_0.3']['pass_cpu_s']} s, asked "
          f"{skip['skip_0.3']['model_asked']} ({skip['cpu_ratio']}x); identical programs {skip['identical_programs']}")
    pool = pool_start(args.repeats)
    print(f"2-worker pool ready: preload off {pool['median_off_s']} s, on {pool['median_on_s']} s ({pool['ratio']}x)")
    if args.out:
        args.out.write_text(json.dumps({"command": " ".join(["python", "benchmarks/bench_pass.py", *sys.argv[1:]]),
                                        "environment": environment(), "model_skip": skip, "pool_start": pool},
                                       indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
