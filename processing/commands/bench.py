"""``arcpro bench``: quality tables, speed ratios, robustness sweeps, picture grids, the report.

    arcpro bench quality --dataset denhaag --limit 100 [--model M] [--methods ...] [--out DIR]
    arcpro bench speed [--model M]
    arcpro bench sweep --name points|incompleteness|noise|all
    arcpro bench pictures --dataset denhaag
    arcpro bench report --out docs          (everything, then docs/benchmarks.md)
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

_EPILOG = """examples:
  arcpro bench quality --dataset denhaag --limit 100
  arcpro bench quality --dataset synthetic --limit 200 --methods arcpro,arcpro-bestk,obb,hull-extrusion
  arcpro bench quality --dataset synthetic-4gon --limit 200 --model runs/small/best.safetensors
  arcpro bench speed
  arcpro bench sweep --name all --buildings 12 --seeds 0,1,2
  arcpro bench report --out docs          # reruns everything (long), then docs/benchmarks.md
  arcpro bench report --out docs --page-only   # docs/benchmarks.md, exactly, from docs/bench/*.json

datasets: denhaag, rotterdam (LOD2 references, sparse sampling, flat / pitched / all rows), ahn3
(real AHN3 clouds, no reference: fit RMSE, #F, R_s), synthetic (held-out seeds, the paper's
augmentation), synthetic-4gon, synthetic-6gon (supplement Table 3).
methods: arcpro, arcpro-bestk, arcpro-refine (the model: greedy, best-of-K, best-of-K + refinement),
obb (upright oriented box), hull-extrusion (convex hull of the points extruded), footprint-lod1
(3dfier-style: the footprint extruded to the 70th height percentile; datasets with footprints only),
ransac (plane detection and assembly).
"""


def _model_arg(p) -> None:
    p.add_argument("--model", default=None, metavar="PATH",
                   help="model checkpoint (.safetensors); default: the shipped model")


def register(subparsers, summary: str) -> None:
    from arcpro_geo.processing.cli import add_deprecated

    p = subparsers.add_parser("bench", help=summary, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
                              description="Measure reconstruction quality (the paper's Table 2 columns) "
                              "and speed, on real and synthetic buildings, against baselines.")
    sub = p.add_subparsers(dest="bench_command", metavar="{quality,speed,sweep,pictures,report}")

    q = sub.add_parser("quality", help="one table row per method on a dataset (md + csv + json)")
    q.add_argument("--dataset", required=True, help="denhaag, rotterdam, ahn3, synthetic, synthetic-4gon, synthetic-6gon")
    q.add_argument("--limit", type=int, default=None, metavar="N", help="first N buildings (synthetic default 500)")
    q.add_argument("--methods", default="arcpro,arcpro-bestk,arcpro-refine,obb,hull-extrusion,footprint-lod1,ransac",
                   help="comma-separated methods (default: all but arcpro-heights and arcpro-roof-fit); known: "
                   "arcpro, arcpro-bestk, arcpro-refine, arcpro-heights, arcpro-roof-fit, obb, hull-extrusion, "
                   "footprint-lod1, ransac")
    q.add_argument("--out", type=Path, default=Path("bench_results"), metavar="DIR", help="output folder (default bench_results)")
    q.add_argument("--seed", type=int, default=0, help="sampling protocol / held-out set seed (default 0)")
    q.add_argument("--lfd-limit", type=int, default=40, metavar="N",
                   help="compute the Light Field Distance on the first N buildings only (default 40; 0 = none)")
    q.add_argument("--samples", type=int, default=5000, help="surface samples per mesh for HD (default 5000)")
    q.add_argument("--candidates", type=int, default=8, metavar="K", dest="best_of",
                   help="K of the best-of-K methods (default 8)")
    add_deprecated(q, "--best-of", "--candidates", dest="best_of", type=int)
    _model_arg(q)
    q.set_defaults(func=_quality)

    s = sub.add_parser("speed", help="decode / encoder / tiling / end-to-end throughput with side-by-side ratios")
    s.add_argument("--buildings", type=int, default=32, help="synthetic buildings decoded per measurement (default 32)")
    s.add_argument("--repeats", type=int, default=2, help="best of this many repeats (default 2)")
    s.add_argument("--threads", type=int, default=2, help="torch threads of this process (default 2)")
    s.add_argument("--no-run", action="store_true", help="skip the arcpro run rows")
    s.add_argument("--out", type=Path, default=Path("bench_results"), metavar="DIR")
    _model_arg(s)
    s.set_defaults(func=_speed)

    w = sub.add_parser("sweep", help="HD vs point count / incompleteness / noise on held-out synthetic buildings")
    w.add_argument("--name", default="all", help="points, incompleteness, noise or all (default)")
    w.add_argument("--buildings", type=int, default=12, help="buildings per value and seed (default 12)")
    w.add_argument("--seeds", default="0,1,2", help="comma-separated seeds: independent building sets (default 0,1,2)")
    w.add_argument("--methods", default="arcpro,obb,hull-extrusion")
    w.add_argument("--out", type=Path, default=Path("bench_results"), metavar="DIR")
    w.add_argument("--images", type=Path, default=None, metavar="DIR", help="PNG folder (default: --out)")
    _model_arg(w)
    w.set_defaults(func=_sweep)

    g = sub.add_parser("pictures", help="grid: input points / our mesh / reference / best baseline")
    g.add_argument("--dataset", default="denhaag", help="a dataset with references (default denhaag)")
    g.add_argument("--buildings", type=int, default=4)
    g.add_argument("--out", type=Path, default=Path("bench_results"), metavar="DIR",
                   help="folder of the record pictures_<dataset>.json (default bench_results)")
    g.add_argument("-o", "--output", type=Path, default=None, metavar="PNG",
                   help="the grid (default: images/bench_grid_<dataset>.png beside --out)")
    _model_arg(g)
    g.set_defaults(func=_pictures)

    r = sub.add_parser("report", help="run every benchmark and write OUT/benchmarks.md (+ OUT/bench, OUT/images)")
    r.add_argument("--out", type=Path, default=Path("docs"), metavar="DIR", help="docs folder (default docs)")
    r.add_argument("--quick", action="store_true", help="tiny sample sizes (a smoke test of the whole report)")
    r.add_argument("--page-only", action="store_true", help="only re-render the page from OUT/bench/*.json")
    _model_arg(r)
    r.set_defaults(func=_report)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _model(args, needed: bool):
    """(predictor, checkpoint description) or (None, None) when no model method is asked for."""
    from arcpro_geo.bench.methods import PredictorUnavailable, load_predictor
    from arcpro_geo.bench.report import describe_checkpoint

    if not needed:
        return None, None
    try:
        return load_predictor(args.model), describe_checkpoint(args.model)
    except PredictorUnavailable as e:
        raise _Fatal(str(e)) from e


class _Fatal(Exception):
    pass


def _fatal(fn):
    def run(args) -> int:
        from arcpro_geo.processing.cli import EXIT_FATAL

        try:
            return fn(args)
        except _Fatal as e:
            print(f"arcpro bench: {e}", file=sys.stderr)
            return EXIT_FATAL
        except FileNotFoundError as e:
            print(f"arcpro bench: input not found: {e}", file=sys.stderr)
            return EXIT_FATAL
    return run


@_fatal
def _quality(args) -> int:
    from arcpro_geo.bench.cases import DATASETS
    from arcpro_geo.bench.methods import ARCPRO_METHODS, parse_methods
    from arcpro_geo.bench.quality import QualitySettings, quality_command, run_quality
    from arcpro_geo.bench.report import quality_markdown, write_quality
    from arcpro_geo.processing.cli import UsageError

    if args.dataset not in DATASETS:
        raise UsageError(f"unknown --dataset {args.dataset!r}; known: {', '.join(DATASETS)}")
    if args.limit is not None and args.limit < 1:
        raise UsageError("--limit must be >= 1")
    if args.samples < 100 or args.lfd_limit < 0 or args.best_of < 2:
        raise UsageError("need --samples >= 100, --lfd-limit >= 0, --candidates >= 2")
    try:
        methods = parse_methods(args.methods)
    except ValueError as e:
        raise UsageError(str(e)) from e
    predictor, info = _model(args, any(m in ARCPRO_METHODS for m in methods))
    settings = QualitySettings(samples=args.samples, lfd_limit=args.lfd_limit, seed=args.seed, best_of=args.best_of)
    command = quality_command(args.dataset, methods, args.limit, settings, args.model)
    result = run_quality(args.dataset, methods, predictor, info, limit=args.limit, settings=settings, log=_log,
                         command=command)
    print(quality_markdown(result))
    paths = write_quality(result, args.out)
    _log("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


@_fatal
def _speed(args) -> int:
    import os

    from arcpro_geo.processing.cli import UsageError

    if args.buildings < 2 or args.repeats < 1 or args.threads < 1:
        raise UsageError("need --buildings >= 2, --repeats >= 1, --threads >= 1")
    os.environ["OMP_NUM_THREADS"] = str(args.threads)  # read when torch is first imported, just below
    from arcpro_geo.bench.speed import run_speed, speed_markdown, write_speed

    predictor, info = _model(args, True)
    result = run_speed(predictor, args.model, info, args.buildings, args.repeats, with_run=not args.no_run, log=_log)
    print(speed_markdown(result))
    write_speed(result, args.out)
    return 0


@_fatal
def _sweep(args) -> int:
    from arcpro_geo.bench.methods import ARCPRO_METHODS, parse_methods
    from arcpro_geo.bench.sweeps import SWEEPS, run_sweep, sweep_command, sweep_markdown, write_sweep
    from arcpro_geo.processing.cli import UsageError

    names = list(SWEEPS) if args.name == "all" else [args.name]
    if any(n not in SWEEPS for n in names):
        raise UsageError(f"unknown --name {args.name!r}; known: {', '.join(SWEEPS)}, all")
    try:
        methods = parse_methods(args.methods)
        seeds = tuple(dict.fromkeys(int(x) for x in args.seeds.split(",") if x.strip()))
    except ValueError as e:
        raise UsageError(f"--methods / --seeds: {e}") from e
    if not seeds or args.buildings < 1:
        raise UsageError("need --seeds with at least one seed and --buildings >= 1")
    predictor, info = _model(args, any(m in ARCPRO_METHODS for m in methods))
    for n in names:
        r = run_sweep(n, methods, predictor, args.buildings, seeds=seeds, log=_log, model_info=info,
                      command=sweep_command(n, methods, args.buildings, seeds, args.model))
        print(f"## HD vs {n}\n\n{sweep_markdown(r)}\n")
        write_sweep(r, args.out, args.images)
    return 0


@_fatal
def _pictures(args) -> int:
    from arcpro_geo.bench.cases import DATASETS
    from arcpro_geo.bench.page import make_pictures
    from arcpro_geo.processing.cli import UsageError

    if args.dataset not in DATASETS or args.dataset == "ahn3" or args.buildings < 1:
        raise UsageError("pictures need a dataset with reference meshes and --buildings >= 1")
    predictor, _ = _model(args, True)
    images = args.output.parent if args.output else args.out.parent / "images"
    print(make_pictures(args.dataset, args.buildings, predictor, args.model, args.out, images))
    return 0


@_fatal
def _report(args) -> int:
    from arcpro_geo.bench.page import ReportPlan, make_report, write_page

    if args.page_only:
        print(write_page(args.out))
        return 0
    plan = ReportPlan.quick() if args.quick else ReportPlan()
    _model(args, True)  # fail before any work when the checkpoint is missing
    print(make_report(args.out, args.model, plan, log=_log))
    return 0
