"""``arcpro synth``: write synthetic training samples (program, point cloud, mesh).

Sample ``i`` uses seed ``S + i``, exactly what training draws online with ``make_sample``, so a
written set can be regenerated or inspected sample by sample.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

_EPILOG = """examples:
  arcpro synth --count 20 --out samples/
  arcpro synth --count 100 --out sfm/ --seed 1000 --preset sfm
  arcpro synth --count 5 --out real/ --footprints ../shared/data/footprints/tudcampus.geojson

per sample (stem sample_<seed>): .json (program, JSON form), .txt (text form), .ply (points),
.obj (compiled mesh); plus manifest.jsonl (one line per sample) and config.json.
"""


def register(subparsers, summary: str) -> None:
    p = subparsers.add_parser(
        "synth", help=summary, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Synthesise random building programs (six architectural tree modes) and their "
        "augmented point clouds, as the model is trained on them, and write them to a folder.",
    )
    p.add_argument("--count", type=int, required=True, metavar="N", help="number of samples")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the first sample (default 0)")
    p.add_argument("--preset", default="paper", choices=["paper", "airborne", "sfm", "flat"],
                   help="augmentation preset: paper (default: segmented building, walls and roofs), "
                   "airborne (roofs dense, walls sparse), sfm (ground points and clutter), flat (no pitched roofs)")
    p.add_argument("--footprints", nargs="+", type=Path, default=(), metavar="FILE",
                   help="real footprint files (GeoJSON/GPKG/...) mixed in as root contours")
    p.add_argument("--footprint-prob", type=float, default=0.5, metavar="P",
                   help="probability of a real root footprint when --footprints is given (default 0.5)")
    p.add_argument("--no-mesh", action="store_true", help="skip compiling the .obj meshes")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import json

    from arcpro_geo.processing.cli import EXIT_OK, EXIT_PARTIAL, FatalError, UsageError
    from arcpro_geo.synth import SYNTH_VERSION, config_to_json, make_sample, preset
    from arcpro_geo.synth.io import write_sample

    if args.count < 1:
        raise UsageError("--count must be at least 1")
    if args.seed < 0:
        raise UsageError("--seed must be >= 0 (numpy seeds are non-negative)")
    for f in args.footprints:
        if not f.exists():
            raise FatalError(f"footprint file not found: {f}")
    try:
        cfg = preset(args.preset, footprint_paths=tuple(str(f) for f in args.footprints),
                     footprint_bank_prob=args.footprint_prob)
    except ValueError as e:
        raise UsageError(str(e)) from e
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "config.json").write_text(json.dumps({"generator": SYNTH_VERSION, "preset": args.preset, "seed": args.seed, "count": args.count,
                                                      "config": config_to_json(cfg)}, indent=1) + "\n")
    failures = 0
    with open(args.out / "manifest.jsonl", "w", encoding="utf-8") as manifest:
        for i in range(args.count):
            seed = args.seed + i
            sample = make_sample(seed, cfg)
            stem = f"sample_{seed:07d}"
            try:
                record = write_sample(sample, args.out, stem, mesh=not args.no_mesh)
            except (ValueError, RuntimeError) as e:  # a compile failure (CompileError is a ValueError)
                failures += 1
                record = write_sample(sample, args.out, stem, mesh=False)
                record["mesh_error"] = str(e)
                print(f"arcpro synth: {stem}: mesh not written: {e}", file=sys.stderr)
            manifest.write(json.dumps(record) + "\n")
    print(f"wrote {args.count} samples to {args.out} ({failures} without mesh)")
    return EXIT_PARTIAL if failures else EXIT_OK
