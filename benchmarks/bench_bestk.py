"""Greedy vs best-of-K vs best-of-K + refinement on held-out synthetic buildings, side by side:
mean HD (linear and squared, unit cube), fit RMSE and time per building, and their ratios to
greedy decoding measured in the same run.

    python benchmarks/bench_bestk.py [--model PATH] [--buildings 50] [--best-of 8]
"""
from __future__ import annotations

import argparse
import sys


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None)
    ap.add_argument("--buildings", type=int, default=50)
    ap.add_argument("--best-of", type=int, default=8)
    ap.add_argument("--dataset", default="synthetic")
    args = ap.parse_args()
    from arcpro_geo.bench.methods import load_predictor
    from arcpro_geo.bench.quality import QualitySettings, run_quality

    methods = ("arcpro", "arcpro-bestk", "arcpro-refine")
    r = run_quality(args.dataset, methods, load_predictor(args.model), None, limit=args.buildings,
                    settings=QualitySettings(lfd_limit=0, best_of=args.best_of),
                    log=lambda m: print(m, file=sys.stderr))
    rows = {x["method"]: x for x in r.rows if x["group"] == "all"}
    base = rows.get("arcpro")
    print(f"{'method':15s} {'R_s':>5s} {'HD':>8s} {'HD2':>8s} {'fit RMSE':>9s} {'s/bldg':>7s}  HD ratio  time ratio")
    for m, x in rows.items():
        hd_ratio = x["hd_unit"] / base["hd_unit"] if base and base["hd_unit"] and x["hd_unit"] else float("nan")
        t_ratio = x["seconds_per_building"] / base["seconds_per_building"] if base else float("nan")
        print(f"{m:15s} {100 * x['success_rate']:4.0f}% {x['hd_unit'] or float('nan'):8.4f} "
              f"{x['hd_sq_unit'] or float('nan'):8.4f} {x['fit_rmse_m'] or float('nan'):9.3f} "
              f"{x['seconds_per_building']:7.3f}  {hd_ratio:8.2f}  {t_ratio:10.2f}")
    if r.skipped:
        print("skipped:", r.skipped)
    return 0


if __name__ == "__main__":
    sys.exit(main())
