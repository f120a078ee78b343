"""What the default output formats cost: ``arcpro run`` on the demo city with the old default
(``cityjson,gpkg``) and the new one (``cityjson,usd,gpkg``), side by side in one process.

    .venv/bin/python benchmarks/formats_cost.py -o docs/bench/formats_cost.json

The city is ``arcpro demo``'s (60 footprints, seed 0) and the model the shipped one. The model
pass is done once: the second run resumes the first's manifest (formats may change between
attempts), so the difference is the writers alone. Prints the export wall time and output sizes.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="exports per format set, best kept (default 3)")
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()

    from arcpro_geo.bench.quality import environment
    from arcpro_geo.processing.options import RunOptions
    from arcpro_geo.processing.run import run_job
    from arcpro_geo.synth.city import make_demo_city

    work = Path(tempfile.mkdtemp(prefix="formats-"))
    city = make_demo_city(work / "city", n_buildings=60, seed=0)
    base = RunOptions(points=tuple(map(str, city.laz_paths)), footprints=str(city.footprints_path),
                      footprint_layer=city.footprints_layer, out=str(work / "run"), formats=("cityjson",), quiet=True)
    first = run_job(base, show_progress=False).report["timings_s"]["wall"]
    rows = []
    for formats in (("cityjson", "gpkg"), ("cityjson", "usd", "gpkg")):
        best = None
        for _ in range(args.repeats):
            rep = run_job(base.replace(formats=formats), show_progress=False).report
            wall = rep["timings_s"]["wall"]
            best = wall if best is None or wall["export"] < best["export"] else best
        run = work / "run"
        files = [p for p in run.rglob("*") if p.is_file() and p.suffix in (".json", ".gpkg", ".usda", ".usdc")
                 and (p.name.startswith(("city", "index")) or p.parent.name == "tiles")]
        sizes = {str(p.relative_to(run)): p.stat().st_size for p in sorted(files)}
        rows.append({"formats": ",".join(formats), "export_s": best["export"], "total_resumed_s": best["total"],
                     "outputs_bytes": sizes})
        print(f"{','.join(formats):22s} export {best['export']:.2f} s  {sizes}")
    shutil.rmtree(work, ignore_errors=True)
    result = {"kind": "formats_cost", "command": "python benchmarks/formats_cost.py " + " ".join(sys.argv[1:]),
              "city": {"footprints": 60, "seed": 0}, "first_run_wall_s": first, "repeats": args.repeats,
              "environment": environment(), "rows": rows}
    print(f"first run (model pass + cityjson): {first['total']:.1f} s; "
          f"USD adds {rows[1]['export_s'] - rows[0]['export_s']:.2f} s of export")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
