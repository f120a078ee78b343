"""Peak RSS of the tiling alone (no model): ``TilingPlan.prepare`` and one pass over every tile of a
demo city folder (``points_*.laz`` + ``footprints.gpkg``, as bench_scale.py makes them), side by
side: the pass in one group (``group_points=0``, the whole city's building points held at once, as
before the groups) and in groups (the default ``group_points``), each in a process of its own.

    .venv/bin/python benchmarks/tiling_memory.py CITY_DIR [CITY_DIR ...] [--make 1000 3000 --work DIR]
        [--configs whole=0 default=] [--python before=PATH] [-o docs/bench/tiling_memory.json]

``--make N``: make the demo city of N buildings (seed 0, in its own process, as bench_scale.py
does) into ``--work``/cityN unless it is there. ``--configs LABEL=GROUP_POINTS`` (empty: the
default); ``--python LABEL=PATH`` also runs the pass, with its defaults, under another interpreter
(a snapshot of the code before the groups). Per run: the RSS after ``prepare``, when the first
building tile comes out and the peak (sampled every 50 ms), wall and CPU seconds, the groups, the
most points the assigner held at once, the points read again by the later groups, and a digest of
every tile and of the summary: the runs of one city must agree on it (checked, ``same_tiles``).
The machine's load average is recorded: on a shared machine compare the CPU seconds.
"""
from __future__ import annotations

import argparse
import dataclasses
import glob
import hashlib
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path


def measure(city: str, group_points: int | None) -> dict:
    import psutil

    from arcpro_geo.tiling import TilingOptions, TilingPlan

    pts = sorted(glob.glob(city + "/points_*.laz"))
    fp = city + "/footprints.gpkg"
    proc = psutil.Process()
    peak, stop = [0], [False]

    def sample():
        while not stop[0]:
            peak[0] = max(peak[0], proc.memory_info().rss)
            time.sleep(0.05)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    rss0 = proc.memory_info().rss
    opts = TilingOptions() if group_points is None else TilingOptions(group_points=group_points)
    plan = TilingPlan.prepare(pts, fp, opts)
    rss_plan = proc.memory_info().rss
    digest = hashlib.sha256()
    n, first = 0, None
    cpu0, t0 = time.process_time(), time.perf_counter()
    for t in plan.iter_building_tiles():
        if first is None:
            first = proc.memory_info().rss
        n += 1
        digest.update(repr((t.id, t.tile, t.ground, t.stats)).encode())
        for a in (t.origin, t.xyz_local, t.classification):
            if a is not None:
                digest.update(a.tobytes())
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    stop[0] = True
    th.join()
    s = plan.summary
    digest.update(repr(dataclasses.replace(s, elapsed_s=0.0)).encode())
    ps = getattr(plan, "pass_stats", None)
    mb = lambda b: round(b / 2**20, 1)  # noqa: E731
    return {"city": city, "buildings": n, "group_points": getattr(plan.options, "group_points", None),
            "groups": len(ps.groups) if ps else 1, "peak_points_held": ps.peak_points_held if ps else None,
            "n_points_read": s.n_points_read, "n_points_reread": ps.n_points_reread if ps else 0,
            "rss_start_mb": mb(rss0), "rss_after_prepare_mb": mb(rss_plan), "rss_at_first_tile_mb": mb(first or 0),
            "peak_mb": mb(peak[0]), "pass_wall_s": round(wall, 2), "pass_cpu_s": round(cpu, 2),
            "digest": digest.hexdigest()[:16]}


def make_city(folder: Path, n: int, seed: int = 0) -> None:
    if (folder / "footprints.gpkg").exists():
        return
    code = (f"from arcpro_geo.synth.city import make_demo_city; make_demo_city({str(folder)!r}, n_buildings={n}, "
            f"seed={seed})")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=folder.parent)


def child(python: str, city: str, group_points: int | None) -> dict:
    cmd = [python, os.path.abspath(__file__), "--child", city]
    if group_points is not None:
        cmd += ["--group-points", str(group_points)]
    # not from the checkout's root: its arcpro_geo/ folder would shadow another interpreter's package
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=os.path.dirname(city) or "/")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cities", nargs="*")
    ap.add_argument("--make", type=int, nargs="*", default=[])
    ap.add_argument("--work", default="/tmp/tiling-memory")
    ap.add_argument("--configs", nargs="*", default=["whole=0", "default="])
    ap.add_argument("--python", action="append", default=[], metavar="LABEL=PATH")
    ap.add_argument("-o", "--output")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--group-points", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(measure(args.child, args.group_points)), flush=True)
        return
    cities = list(args.cities)
    for n in args.make:
        folder = Path(args.work) / f"city{n}"
        folder.parent.mkdir(parents=True, exist_ok=True)
        make_city(folder, n)
        cities.append(str(folder))
    runs = [(lab, sys.executable, int(v) if v else None) for lab, v in (c.split("=", 1) for c in args.configs)]
    runs += [(lab, path, None) for lab, path in (p.split("=", 1) for p in args.python)]
    rows = []
    for city in cities:
        got = []
        for label, python, gp in runs:
            r = {"label": label, **child(python, city, gp), "load_average_1m": round(os.getloadavg()[0], 2)}
            print(json.dumps(r), flush=True)
            got.append(r)
        same = len({r["digest"] for r in got}) == 1
        for r in got:
            r["same_tiles"] = same
        rows += got
        if not same:
            print(f"{city}: the runs disagree on the tiles", file=sys.stderr)
    print("\n| city | run | groups | points held at most | points read again | peak RSS MB | at first tile MB | "
          "pass CPU s |\n|---|---|---|---|---|---|---|---|")
    for r in rows:
        held = f"{r['peak_points_held']:,}" if r["peak_points_held"] is not None else "-"
        print(f"| {r['buildings']:,} | {r['label']} | {r['groups']} | {held} | {r['n_points_reread']:,} | "
              f"{r['peak_mb']:.0f} | {r['rss_at_first_tile_mb']:.0f} | {r['pass_cpu_s']:.1f} |")
    if args.output:
        from importlib.metadata import version

        from arcpro_geo.bench.quality import environment

        env = environment()
        env["versions"].update({n: version(n) for n in ("laspy", "lazrs")})
        doc = {"kind": "tiling_memory", "command": "python " + " ".join(sys.argv),
               "note": "one process per run; RSS sampled every 50 ms; the machine was shared (2 cores, a training run "
                       "on one): compare CPU seconds, not wall seconds",
               "environment": env, "rows": rows}
        Path(args.output).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
