"""End-to-end throughput, scaling and memory of ``arcpro run``, measured side by side in one run.

    .venv/bin/python benchmarks/bench_scale.py [--sizes 150 1000 3000] [--workers 1 2] \
        [--delft] [--small 20] [--python before=../old/.venv/bin/python] \
        [-o docs/bench/scale.json] [--plot docs/images/scale.png]

For every synthetic city size (the demo city generator, seed 0, made once per size in its own
process) and every worker count, ``arcpro run`` runs as a user starts it (a new process: start-up,
model loading, tiling, the model pass, compile, fit, the default formats), with the shipped model.
``--delft`` adds the real Delft tile (2 LAZ files, 160 BGT footprints) and ``--small N`` a job of N
buildings, whose time is mostly start-up. Measured per run: wall seconds, buildings/s, CPU seconds
of the whole process tree, the peak of the tree's summed RSS (sampled every 50 ms), and the run's
own per-stage timings (report.json ``timings_s``). ``--python LABEL=PATH`` runs every job also
with another interpreter (another checkout's virtual environment: the code before a change),
alternating with this one job by job. Printed: a table per run and the ratios (2 workers / 1
worker; this checkout / the other one) of the same jobs in the same invocation; the plot is
log-log time and peak memory against city size.

The machine's load average is recorded with every run: on a shared machine compare the ratios and
the CPU seconds, not the absolute wall times.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DELFT = ROOT.parent / "shared" / "data" / "delft"


def _tree_sampler(proc: subprocess.Popen, out: dict, every_s: float = 0.0) -> None:
    """Peak summed RSS and the CPU seconds of ``proc`` and its descendants until it exits; with
    ``every_s`` also the tree's RSS every ``every_s`` seconds (``out["timeline"]``: [s, MB])."""
    import psutil

    try:
        root = psutil.Process(proc.pid)
    except psutil.NoSuchProcess:
        return
    cpu: dict[int, float] = {}
    t0, next_t = time.perf_counter(), 0.0
    while proc.poll() is None:
        total = 0
        try:
            procs = [root] + root.children(recursive=True)
        except psutil.NoSuchProcess:
            break
        for p in procs:
            try:
                total += p.memory_info().rss
                t = p.cpu_times()
                cpu[p.pid] = t.user + t.system + getattr(t, "children_user", 0) + getattr(t, "children_system", 0)
            except psutil.NoSuchProcess:
                pass
        out["peak_rss_mb"] = max(out.get("peak_rss_mb", 0.0), total / 2**20)
        if every_s and time.perf_counter() - t0 >= next_t:
            out.setdefault("timeline", []).append([round(time.perf_counter() - t0, 1), round(total / 2**20, 1)])
            next_t += every_s
        out["cpu_s_sampled"] = sum(cpu.values())
        time.sleep(0.05)


def run_once(args: list[str], run_dir: Path, python: str = sys.executable, timeline_s: float = 0.0) -> dict:
    cmd = [python, "-m", "arcpro_geo.processing", "run", *args, "--out", str(run_dir), "--quiet"]
    env = dict(os.environ)
    before = os.times()
    t0 = time.perf_counter()
    # from the run's parent folder: ``python -m`` puts the working directory first on sys.path, and
    # a checkout's own arcpro_geo/ there would shadow the interpreter's (another checkout's) package
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=run_dir.parent)
    sampled: dict = {}
    th = threading.Thread(target=_tree_sampler, args=(proc, sampled, timeline_s), daemon=True)
    th.start()
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    th.join(timeout=5)
    after = os.times()
    if proc.returncode not in (0, 1) or not (run_dir / "report.json").is_file():  # 1: finished, some buildings failed
        raise SystemExit(f"arcpro run failed ({proc.returncode}): {' '.join(cmd)}\n{stderr[-3000:]}")
    report = json.loads((run_dir / "report.json").read_text())
    counts = report["counts"]
    n = sum(counts.values())
    return {
        "wall_s": round(wall, 2),
        "buildings": n,
        "buildings_per_s": round(n / wall, 2),
        "cpu_s": round((after.children_user - before.children_user) + (after.children_system - before.children_system), 2),
        "peak_rss_mb": round(sampled.get("peak_rss_mb", 0.0), 1),
        "counts": counts,
        "timings_s": report.get("timings_s"),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "exit_code": proc.returncode,
        **({"rss_timeline_mb": sampled.get("timeline", [])} if timeline_s else {}),
    }


def make_city(folder: Path, n: int, seed: int) -> dict:
    """The demo city of ``n`` footprints in its own process (its memory is not the run's)."""
    code = ("import json, sys; from arcpro_geo.synth.city import make_demo_city; "
            f"c = make_demo_city({str(folder)!r}, n_buildings={n}, seed={seed}); "
            "print(json.dumps({'points': [str(p) for p in c.laz_paths], 'footprints': str(c.footprints_path), "
            "'n_buildings': c.n_buildings, 'n_points': c.n_points}))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _row(name: str, r: dict) -> str:
    t = (r.get("timings_s") or {}).get("wall", {})
    stages = ", ".join(f"{k} {v:.1f}" for k, v in t.items() if k != "total")
    return (f"| {name} | {r['buildings']} | {r['wall_s']:.1f} | {r['buildings_per_s']:.1f} | {r['cpu_s']:.1f} | "
            f"{r['peak_rss_mb']:.0f} | {stages} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="*", default=[150, 1000], help="synthetic city sizes (none: only --delft / --small)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--delft", action="store_true", help="also the Delft tile (../shared/data/delft)")
    ap.add_argument("--small", type=int, default=0, help="also a job of this many buildings (start-up)")
    ap.add_argument("--python", action="append", default=[], metavar="LABEL=PATH",
                    help="also run every job with this interpreter (e.g. an older checkout's venv)")
    ap.add_argument("--no-current", action="store_true",
                    help="run the jobs only with the --python interpreters (e.g. the code before a change, "
                         "measured from a snapshot while this checkout is being edited)")
    ap.add_argument("--timeline", type=float, default=0.0, metavar="S",
                    help="also record the process tree's RSS every S seconds (rss_timeline_mb: [s, MB])")
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("-o", "--out", type=Path, default=None)
    ap.add_argument("--plot", type=Path, default=None)
    args = ap.parse_args()
    from arcpro_geo.bench.quality import environment
    from arcpro_geo.bench.report import describe_checkpoint
    from arcpro_geo.processing.predictor import DEFAULT_CHECKPOINT

    work = args.work or Path(tempfile.mkdtemp(prefix="bench-scale-"))
    jobs: list[tuple[str, int, list[str]]] = []
    cities = {}
    sizes = sorted(set(args.sizes + ([args.small] if args.small else [])))
    for n in sizes:
        t0 = time.perf_counter()
        cities[n] = make_city(work / f"city{n}", n, args.seed)
        print(f"city {n}: {cities[n]['n_points']:,} points, made in {time.perf_counter() - t0:.1f} s", flush=True)
        for w in args.workers if n != args.small or n in args.sizes else [1]:
            jobs.append((f"city {n}", w, ["--points", *cities[n]["points"], "--footprints", cities[n]["footprints"],
                                          "--workers", str(w)]))
    if args.delft:
        if not DELFT.is_dir():
            raise SystemExit(f"--delft: {DELFT} is missing")
        for w in args.workers:
            jobs.append(("delft", w, ["--points", str(DELFT / "ahn3_cropped_1.laz"), str(DELFT / "ahn3_cropped_2.laz"),
                                      "--footprints", str(DELFT / "bgt_pand.sqlite"), "--points-crs", "EPSG:28992",
                                      "--workers", str(w)]))
    pythons = [("current", sys.executable)] * (not args.no_current) + [tuple(p.split("=", 1)) for p in args.python]
    if not pythons:
        raise SystemExit("--no-current needs at least one --python LABEL=PATH")
    results = []
    print("| job | buildings | wall s | buildings/s | CPU s | peak RSS MB | stages (wall s) |\n|---|---|---|---|---|---|---|")
    for name, w, a in jobs:
        for label, python in pythons:
            r = run_once(a, work / f"run-{label}-{name.replace(' ', '')}-{w}", python, args.timeline)
            r.update(code=label, job=name, workers=w,
                     size=cities[int(name.split()[1])]["n_buildings"] if name.startswith("city") else 160)
            results.append(r)
            print(_row(f"{name}, {w} worker{'s' if w > 1 else ''}" + (f" ({label})" if len(pythons) > 1 else ""), r),
                  flush=True)
    ratios = []
    for label, _ in pythons:
        for name in dict.fromkeys(r["job"] for r in results):
            by_w = {r["workers"]: r for r in results if r["job"] == name and r["code"] == label}
            for w, r in by_w.items():
                if w != 1 and 1 in by_w:
                    ratios.append({"code": label, "job": name, "workers": w, "kind": "workers",
                                   "ratio": round(by_w[1]["wall_s"] / r["wall_s"], 3)})
                    print(f"{name} ({label}): {w} workers / 1 worker = {ratios[-1]['ratio']:.2f}x")
    for label, _ in pythons[1:] if not args.no_current else []:
        for r in results:
            if r["code"] == label:
                cur = next(c for c in results if c["code"] == "current" and c["job"] == r["job"] and c["workers"] == r["workers"])
                ratios.append({"code": f"current/{label}", "job": r["job"], "workers": r["workers"], "kind": "speedup",
                               "ratio": round(r["wall_s"] / cur["wall_s"], 3),
                               "cpu_ratio": round(r["cpu_s"] / max(cur["cpu_s"], 1e-9), 3)})
                print(f"{r['job']}, {r['workers']} worker(s): current is {ratios[-1]['ratio']:.2f}x faster than "
                      f"{label} (CPU {ratios[-1]['cpu_ratio']:.2f}x)")
    doc = {
        "kind": "scale",
        "command": "python benchmarks/bench_scale.py " + " ".join(sys.argv[1:]),
        "pythons": {label: path for label, path in pythons},
        "environment": environment(),
        "model": describe_checkpoint(str(DEFAULT_CHECKPOINT)),
        "cities": {str(k): v | {"points": None} for k, v in cities.items()},
        "results": results,
        "ratios": ratios,
    }
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.out}")
    if args.plot:
        plot(results, args.plot)
        print(f"wrote {args.plot}")


def plot(results: list[dict], path: Path) -> None:
    """Log-log wall time and peak RSS against city size: one line per worker count and, where the
    results hold several codes (``code``: current, before, ...), per code."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    codes = list(dict.fromkeys(r.get("code", "current") for r in results))
    for code in codes:
        for w in sorted({r["workers"] for r in results}):
            rows = sorted((r for r in results if r["job"].startswith("city") and r["workers"] == w
                           and r.get("code", "current") == code), key=lambda r: r["size"])
            if not rows:
                continue
            label = f"{w} worker{'s' if w > 1 else ''}" + (f" ({code})" if len(codes) > 1 else "")
            style = "o-" if code == codes[-1] else "s--"
            x = [r["size"] for r in rows]
            axes[0].loglog(x, [r["wall_s"] for r in rows], style, label=label)
            axes[1].loglog(x, [r["peak_rss_mb"] for r in rows], style, label=label)
    axes[0].set(xlabel="buildings", ylabel="wall time (s)", title="arcpro run: time")
    axes[1].set(xlabel="buildings", ylabel="peak RSS of the process tree (MB)", title="arcpro run: memory")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
