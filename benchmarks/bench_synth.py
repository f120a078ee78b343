"""Synthesis throughput: samples/s of ``make_sample`` on one core and where the time goes.

    OMP_NUM_THREADS=1 python benchmarks/bench_synth.py [--count 400] [--compile 50]

Prints, for each preset, samples/s from wall-clock and from process CPU time (the CPU figure is
the one to trust on a shared machine), then a per-stage split measured in a second, instrumented
pass (stage timers add a little overhead, so the shares, not the sums, are the point). With
``--compile K`` it also times ``compile_program`` on K samples: training does not need meshes
(points are sampled analytically), the figure says what writing meshes costs.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections import defaultdict
from contextlib import contextmanager

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from arcpro_geo.synth import make_sample, preset  # noqa: E402
from arcpro_geo.synth import sampling as S  # noqa: E402
from arcpro_geo.synth import trees as T  # noqa: E402

STAGES = [
    (T, "root_footprint", "root footprint"),
    (T, "contract_child", "children: contraction (M=1)"),
    (T, "cell_children", "children: bisection cells"),
    (T, "canonicalize", "canonical BFS order"),
    (S, "surfaces", "surface tables"),
    (S, "surface_points", "5N visible surface points"),
    (S, "drop_holes", "incompleteness holes"),
    (S, "add_noise", "noise"),
    (S, "ground_points", "ground points"),
    (S, "outlier_points", "outliers"),
]


def run(count: int, name: str, seed0: int) -> tuple[float, float, int]:
    cfg = preset(name)
    make_sample(seed0 - 1, cfg)  # warm caches and imports
    w0, c0 = time.perf_counter(), time.process_time()
    n_points = 0
    for s in range(seed0, seed0 + count):
        n_points += len(make_sample(s, cfg).points)
    return time.perf_counter() - w0, time.process_time() - c0, n_points


@contextmanager
def instrumented(totals: dict):
    saved = []
    for mod, attr, label in STAGES:
        fn = getattr(mod, attr)
        saved.append((mod, attr, fn))

        def timed(*a, _fn=fn, _label=label, **k):
            t = time.process_time()
            try:
                return _fn(*a, **k)
            finally:
                totals[_label] += time.process_time() - t

        setattr(mod, attr, timed)
    try:
        yield
    finally:
        for mod, attr, fn in saved:
            setattr(mod, attr, fn)


def split(count: int, name: str, seed0: int) -> None:
    cfg = preset(name)
    totals: dict[str, float] = defaultdict(float)
    c0 = time.process_time()
    with instrumented(totals):
        for s in range(seed0, seed0 + count):
            make_sample(s, cfg)
    total = time.process_time() - c0
    inner = sum(totals.values())
    print(f"  per-stage split ({name}, {count} samples, CPU ms per sample):")
    for _, _, label in STAGES:
        if totals[label] > 0:
            print(f"    {label:32s} {1e3 * totals[label] / count:7.3f}  ({100 * totals[label] / total:4.1f} %)")
    print(f"    {'other (tree logic, glue)':32s} {1e3 * (total - inner) / count:7.3f}  ({100 * (total - inner) / total:4.1f} %)")


def bench_compile(k: int, seed0: int) -> None:
    from arcpro_geo.compiler import compile_program

    samples = [make_sample(s) for s in range(seed0, seed0 + k)]
    failures = []
    c0 = time.process_time()
    for smp in samples:
        try:
            compile_program(smp.program)
        except ValueError as e:
            failures.append((smp.seed, str(e)[:60]))
    dt = time.process_time() - c0
    print(f"compile_program: {k / dt:7.1f} programs/s (CPU), {len(failures)} of {k} failed")
    for seed, msg in failures[:5]:
        print(f"    seed {seed}: {msg}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=400, help="samples per preset (default 400)")
    ap.add_argument("--seed", type=int, default=100_000, help="first seed")
    ap.add_argument("--compile", type=int, default=0, metavar="K", help="also time compile_program on K samples")
    args = ap.parse_args(argv)
    print(f"make_sample throughput, one process, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    for name in ("paper", "airborne", "sfm"):
        wall, cpu, n_points = run(args.count, name, args.seed)
        print(f"{name:9s} {args.count / cpu:7.1f} samples/s (CPU)   {args.count / wall:7.1f} samples/s (wall)   "
              f"mean N {n_points / args.count:6.0f}")
    split(max(args.count // 2, 1), "paper", args.seed)
    if args.compile:
        bench_compile(args.compile, args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
