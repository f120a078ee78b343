"""The fitted roof candidate on Delft, this checkout against another one, building by building.

    python benchmarks/bench_fit_ab.py --python before=OLD/.venv/bin/python [--keep 1.0] \
        [--rounds 2] [-o docs/bench/fit_ab.json]

The model pass's learning-free candidate (``processing.modelpass._fitted_candidate`` under the
run's default options: the parts fit, its flat variant, their compiles with every check, the fit
to the points) is what ``arcpro run`` spends most of its time on. This machine's speed drifts by
a quarter between identical runs minutes apart, so two whole runs one after the other do not
compare code: here one worker process per checkout (``--python LABEL=PATH``: another checkout's
virtual environment) gets the same buildings, and they take turns building by building (the order
of the pair alternating), so both see the same machine. Each worker reports the CPU seconds of
each building's candidate (``time.process_time``) and what it made (the world program and its
fit RMSE); printed: the CPU of each checkout, their ratio, the buildings whose candidates differ,
and the per-stage sums of the run's own timings. ``--keep`` thins the points first as
``delft_gis.py`` does (0.12: about 1 point/m2, 0.036: about 0.3).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
import sys
import tempfile
import time
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DELFT = ROOT.parent / "shared" / "data" / "delft"


def _worker(tiles_file: str) -> None:
    """Read building indices on stdin, answer one JSON line each on stdout."""
    import numpy as np

    from arcpro_geo.processing import modelpass as mp
    from arcpro_geo.processing.options import RunOptions

    tiles = pickle.loads(Path(tiles_file).read_bytes())
    defaults = {f.name: f.default for f in dataclasses.fields(RunOptions)}  # the run's defaults
    opts = mp.PassOptions.from_run(types.SimpleNamespace(**defaults))
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        i = int(line)
        t = tiles[i]
        t0 = time.process_time()
        b = mp._Building(t, t.xyz_local.astype(np.float64), opts, 0.0)
        cand = mp._fitted_candidate(b)
        cpu = time.process_time() - t0
        print(json.dumps({"i": i, "id": t.id, "cpu_s": cpu, "timings_s": b.timings,
                          "program": None if cand is None else repr(cand[0]),
                          "rmse_m": None if cand is None else cand[1].rmse_m}), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", action="append", default=[], metavar="LABEL=PATH")
    ap.add_argument("--keep", type=float, default=1.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("-o", "--out", type=Path, default=None)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return _worker(args.worker)
    if not args.python:
        ap.error("--python LABEL=PATH is required (the checkout to compare with)")

    from arcpro_geo.bench.quality import environment
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from ab_workers import start_workers, take_turns
    from delft_gis import thin

    if not DELFT.is_dir():
        raise SystemExit(f"{DELFT} is missing (../shared/data/delft)")
    pythons = [("current", sys.executable)] + [tuple(p.split("=", 1)) for p in args.python]
    with tempfile.TemporaryDirectory() as tmp:
        laz = thin([DELFT / "ahn3_cropped_1.laz", DELFT / "ahn3_cropped_2.laz"], args.keep, Path(tmp))
        plan = TilingPlan.prepare([str(p) for p in laz], str(DELFT / "bgt_pand.sqlite"),
                                  TilingOptions(points_crs="EPSG:28992"))
        tiles = [t for t in plan.iter_building_tiles() if t.n_points > 0]
        tiles_file = Path(tmp) / "tiles.pkl"
        tiles_file.write_bytes(pickle.dumps(tiles))
        workers = start_workers(pythons, __file__, str(tiles_file), tmp)
        rows = take_turns(workers, len(tiles), args.rounds, lambda label, i, r: str(i))
    summary = {}
    for label, _ in pythons:
        stages: dict[str, float] = {}
        for row in rows[label]:
            for k, v in row["timings_s"].items():
                stages[k] = stages.get(k, 0.0) + v / args.rounds
        summary[label] = {"cpu_s": sum(row["cpu_s"] for row in rows[label]) / args.rounds,
                          "stages_s": {k: round(v, 3) for k, v in stages.items() if v}}
    base = rows["current"]
    ratios, differ = {}, {}
    for label, _ in pythons[1:]:
        ratios[label] = summary[label]["cpu_s"] / summary["current"]["cpu_s"]
        differ[label] = sorted({a["id"] for a, b in zip(base, rows[label])
                                if (a["program"], a["rmse_m"]) != (b["program"], b["rmse_m"])})
    for label, s in summary.items():
        print(f"{label}: {s['cpu_s']:.1f} s CPU for {len(tiles)} buildings ({1e3 * s['cpu_s'] / len(tiles):.0f} ms each); "
              f"stages {s['stages_s']}")
    for label in ratios:
        print(f"current is {ratios[label]:.2f}x faster than {label}; candidates that differ: {len(differ[label])}"
              + (f" ({', '.join(differ[label][:5])}{' ...' if len(differ[label]) > 5 else ''})" if differ[label] else ""))
    if args.out:
        doc = {"kind": "fit_ab", "command": "python benchmarks/bench_fit_ab.py " + " ".join(sys.argv[1:]),
               "environment": environment(), "pythons": dict(pythons), "keep": args.keep,
               "rounds": args.rounds, "buildings": len(tiles), "summary": summary,
               "ratios": {k: round(v, 3) for k, v in ratios.items()}, "differ": differ,
               "rows": {label: [{k: row[k] for k in ("i", "id", "round", "cpu_s")} for row in rows[label]]
                        for label in rows}}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(doc, indent=1))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
