"""Model and pipeline speed, ratios side by side in one run (wraps ``arcpro bench speed``).

Prints buildings/s of batched decoding with and without the KV cache, batched vs one building at
a time, encoder ms/building, predict + compile with 1 and 2 worker processes, Delft tiling
throughput and ``arcpro run`` on Delft with 1 and 2 workers, then the ratios of each pair.

    python benchmarks/bench_model.py [--model PATH] [--buildings 32] [--threads 2] [--no-run]
"""
from __future__ import annotations

import argparse
import os
import sys


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="checkpoint (default: the shipped model)")
    ap.add_argument("--buildings", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2, help="torch threads (set before torch loads)")
    ap.add_argument("--no-run", action="store_true", help="skip the arcpro run rows")
    args = ap.parse_args()
    os.environ["OMP_NUM_THREADS"] = str(args.threads)
    from arcpro_geo.bench.methods import load_predictor
    from arcpro_geo.bench.report import describe_checkpoint
    from arcpro_geo.bench.speed import run_speed, speed_markdown

    predictor = load_predictor(args.model)
    result = run_speed(predictor, args.model, describe_checkpoint(args.model), args.buildings, args.repeats,
                       with_run=not args.no_run, log=lambda m: print(m, file=sys.stderr))
    print(speed_markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
