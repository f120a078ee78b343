"""Demo city generation speed: seconds per stage, buildings/s and points/s, peak memory, file sizes.

    .venv/bin/python benchmarks/bench_city_gen.py [--buildings 60 1090] [--seed 0] [--out DIR]

Each size is generated once into its own folder (a temporary one unless --out is given); the
stage times (layout = synthesis and placement, scan, write) come from the generator's log.
``cpu s`` is the process's CPU time (all threads): on 2 shared cores where other jobs run at a
higher priority the wall-clock times mostly measure waiting, so compare CPU times there.
"""
from __future__ import annotations

import argparse
import logging
import re
import resource
import tempfile
import time
from pathlib import Path

from arcpro_geo.synth.city import make_demo_city


class _Stages(logging.Handler):
    def __init__(self):
        super().__init__()
        self.text = ""

    def emit(self, record):
        self.text = record.getMessage()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--buildings", type=int, nargs="+", default=[60, 1090])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    stages = _Stages()
    log = logging.getLogger("arcpro_geo.synth.city")
    log.addHandler(stages)
    log.setLevel(logging.INFO)
    print(f"{'buildings':>9} {'points':>10} {'total s':>8} {'cpu s':>7} {'layout s':>8} {'scan s':>7} {'write s':>7} "
          f"{'bldg/s':>7} {'Mpts/s':>7} {'LAZ MB':>7} {'peak RSS MB':>11}")
    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or Path(tmp)
        for n in args.buildings:
            t, c = time.perf_counter(), time.process_time()
            city = make_demo_city(root / f"city_{n}", n_buildings=n, seed=args.seed)
            total, cpu = time.perf_counter() - t, time.process_time() - c
            layout, scan, write = (float(v) for v in re.findall(r"([0-9.]+) s", stages.text))
            laz_mb = sum(p.stat().st_size for p in city.laz_paths) / 1e6
            rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            print(f"{n:>9} {city.n_points:>10} {total:>8.2f} {cpu:>7.2f} {layout:>8.2f} {scan:>7.2f} {write:>7.2f} "
                  f"{n / total:>7.1f} {city.n_points / total / 1e6:>7.2f} {laz_mb:>7.1f} {rss_mb:>11.0f}")


if __name__ == "__main__":
    main()
