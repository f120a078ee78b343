"""The export of a finished run, this checkout against another one, side by side.

    python benchmarks/bench_export_ab.py --python before=OLD/.venv/bin/python [--buildings 60] \
        [--formats cityjson,usd,gpkg] [--rounds 3] [-o docs/bench/export_ab.json]

``arcpro run`` writes its formats at the end, in the driver, one building at a time: on Delft about
60 ms a building for the default formats, three times what the throughput issue allows a whole
building. Here the demo city (``--buildings`` footprints, seed 0) is run once with this checkout;
then one worker process per checkout (``--python LABEL=PATH``: another checkout's virtual
environment) writes that run's records (``export.run_dir.iter_run``, as the run does) in
``--formats``, the workers taking turns, ``--rounds`` times each, the order alternating. Printed:
each checkout's best wall and CPU seconds of the writing alone (imports and the record reading
are not timed apart: they are the same in both), the ratio, and whether the files are the same
(the GeoPackage compared by its rows, its header holding a time stamp).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path


def _worker(run_dir: str) -> None:
    """Read ``out_dir formats`` lines on stdin; write the run's records there; answer one JSON line."""
    from arcpro_geo.export import write_outputs
    from arcpro_geo.export.run_dir import iter_run
    from arcpro_geo.processing.manifest import RunManifest

    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        out_dir, formats = line.split()
        config_hash = json.loads((Path(run_dir) / "report.json").read_text())["config_hash"]
        with RunManifest.open(run_dir, config_hash) as manifest:
            records, meta = iter_run(run_dir, models=manifest.mesh)  # the run's own meshes, as the run exports them
            t0, c0 = time.perf_counter(), time.process_time()
            written = write_outputs(records, meta, out_dir, formats)
        print(json.dumps({"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                          "files": {k: str(v) for k, v in written.items()}}), flush=True)


def _same(a: Path, b: Path) -> bool:
    if a.suffix == ".gpkg":
        import geopandas as gpd

        x, y = gpd.read_file(a), gpd.read_file(b)
        return x.drop(columns="geometry").equals(y.drop(columns="geometry")) and x.geometry.equals(y.geometry)
    return a.read_bytes() == b.read_bytes()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", action="append", default=[], metavar="LABEL=PATH")
    ap.add_argument("--buildings", type=int, default=60)
    ap.add_argument("--formats", default="cityjson,usd,gpkg")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("-o", "--out", type=Path, default=None)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return _worker(args.worker)
    if not args.python:
        ap.error("--python LABEL=PATH is required (the checkout to compare with)")

    from arcpro_geo.bench.quality import environment
    from arcpro_geo.processing.options import RunOptions

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from ab_workers import start_workers, take_turns
    from arcpro_geo.processing.run import run_job
    from arcpro_geo.synth.city import make_demo_city

    pythons = [("current", sys.executable)] + [tuple(p.split("=", 1)) for p in args.python]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        city = make_demo_city(tmp / "city", n_buildings=args.buildings, seed=0)
        run_dir = tmp / "run"
        run_job(RunOptions(points=tuple(map(str, city.laz_paths)), footprints=str(city.footprints_path),
                           footprint_layer=city.footprints_layer,
                           out=str(run_dir), formats=("gpkg",), quiet=True), show_progress=False)
        workers = start_workers(pythons, __file__, str(run_dir), tmp)
        rows = take_turns(workers, 1, args.rounds, lambda label, i, r: f"{tmp / f'{label}-{r}'} {args.formats}")
        base = rows["current"][0]["files"]
        same = {label: all(_same(Path(base[k]), Path(rows[label][0]["files"][k])) for k in base)
                for label, _ in pythons[1:]}
    best = {label: {"wall_s": min(x["wall_s"] for x in rs), "cpu_s": min(x["cpu_s"] for x in rs)}
            for label, rs in rows.items()}
    for label, b in best.items():
        print(f"{label}: {b['wall_s']:.2f} s wall, {b['cpu_s']:.2f} s CPU for {args.buildings} buildings "
              f"({1e3 * b['wall_s'] / args.buildings:.1f} ms each) in {args.formats}")
    ratios = {label: best[label]["wall_s"] / best["current"]["wall_s"] for label, _ in pythons[1:]}
    for label, ratio in ratios.items():
        print(f"current is {ratio:.2f}x faster than {label}; files the same: {same[label]}")
    if args.out:
        doc = {"kind": "export_ab", "command": "python benchmarks/bench_export_ab.py " + " ".join(sys.argv[1:]),
               "environment": environment(), "buildings": args.buildings, "formats": args.formats,
               "rounds": args.rounds, "best": best, "rounds_s": {k: [x["wall_s"] for x in v] for k, v in rows.items()},
               "ratios": {k: round(v, 3) for k, v in ratios.items()}, "same_files": same}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
