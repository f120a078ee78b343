"""``arcpro demo``: synthesise a small city, run the whole job on it, print outputs and accuracy."""
from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers, summary: str) -> None:
    p = subparsers.add_parser(
        "demo", help=summary, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Synthesise a demo city (buildings from the program synthesiser on streets, an airborne "
        "LiDAR-like scan written as LAZ in EPSG:28992 with classes, a footprints GeoPackage, the true programs), "
        "run the full 'arcpro run' job on it with every export format, and report the accuracy against the "
        "known truth (mean Hausdorff distance, layer-count accuracy).",
        epilog="example:\n  arcpro demo --out demo-run\n\nThe city is in DIR/city, the run in DIR/run.")
    p.add_argument("--out", type=Path, default=Path("demo-run"), metavar="DIR", help="output folder (default: demo-run)")
    p.add_argument("--buildings", type=int, default=60, metavar="N", help="number of footprints (default: 60)")
    p.add_argument("--seed", type=int, default=0, help="city seed (default: 0)")
    p.add_argument("--model", default=None, metavar="PATH", help="model checkpoint (default: the shipped model)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default: 1)")
    p.add_argument("--formats", default="all", help="export formats (default: all)")
    p.add_argument("--footprint-prior", action=argparse.BooleanOptionalAction, default=_prior_default(),
                   help="snap the predicted root outline to the footprint (default: as arcpro run)")
    p.add_argument("--quiet", action="store_true", help="no progress bars and no summary (as arcpro run)")
    p.set_defaults(func=_demo)


def _prior_default() -> bool:
    from arcpro_geo.processing.options import RunOptions

    return RunOptions.__dataclass_fields__["footprint_prior"].default


def _demo(args) -> int:
    from arcpro_geo.processing.cli import EXIT_OK, EXIT_PARTIAL, UsageError
    from arcpro_geo.processing.commands.run import execute
    from arcpro_geo.processing.options import RunConfigError, RunOptions

    if args.buildings < 6:
        raise UsageError(f"--buildings must be >= 6 (the demo city's hard cases need room), got {args.buildings}")
    city_dir, run_dir = args.out / "city", args.out / "run"
    from arcpro_geo.processing.extras import require, require_for_run

    require("model", "gis")  # before the options: checking them reads CRSs (pyproj)
    try:  # check the options (and so the model) before spending time on the city
        opts_check = RunOptions(points=("city.laz",), footprints="footprints.gpkg", out=str(run_dir),
                                model=args.model, formats=args.formats, workers=args.workers)
    except RunConfigError as e:
        raise UsageError(str(e)) from e
    require_for_run(opts_check.formats)
    from arcpro_geo.processing.cli import FatalError
    from arcpro_geo.processing.predictor import ModelLoadError, resolve_spec

    try:
        resolve_spec(args.model)
    except ModelLoadError as e:
        raise (UsageError if e.setup else FatalError)(str(e)) from None
    from arcpro_geo.synth.city import load_demo_city, make_demo_city

    try:
        city = load_demo_city(city_dir)
        if city.seed != args.seed or city.n_buildings != args.buildings:
            raise FileNotFoundError
        print(f"demo city: reusing {city_dir}")
    except (FileNotFoundError, KeyError, ValueError):
        print(f"demo city: synthesising {args.buildings} buildings (seed {args.seed}) in {city_dir} ...")
        city = make_demo_city(city_dir, n_buildings=args.buildings, seed=args.seed)
    opts = RunOptions(points=tuple(map(str, city.laz_paths)), footprints=str(city.footprints_path),
                      footprint_layer=city.footprints_layer, out=str(run_dir), model=args.model,
                      formats=args.formats, workers=args.workers, footprint_prior=args.footprint_prior,
                      quiet=args.quiet)
    code = execute(opts, "demo")
    if code not in (EXIT_OK, EXIT_PARTIAL):
        return code
    from arcpro_geo.processing.demo import demo_text, score_demo, write_accuracy

    acc = score_demo(run_dir, city.truth_path)
    write_accuracy(run_dir, acc)
    print(demo_text(acc))
    print(f"outputs: {run_dir} (programs.jsonl, report.json, city files); inputs: {city_dir}")
    return code
