"""``arcpro predict``: one building per point-cloud file -> its program (text or JSON)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

SUFFIXES = (".ply", ".las", ".laz", ".xyz", ".txt", ".npy")
GIS_SUFFIXES = (".ply", ".las", ".laz")  # read with laspy / open3d: the 'gis' extra
PREDICT_MIN_POINTS = 20  # a single cloud without its footprint: the model needs enough points to see an outline


def register(subparsers, summary: str) -> None:
    p = subparsers.add_parser(
        "predict", help=summary, description=(
            "Predict an architectural program for each input point cloud (one building per file; "
            ".ply .las .laz .xyz .npy). All inputs are decoded together in batches. Without -o or "
            "--out the programs are printed in canonical text form. A file that cannot be read or "
            "has too few points is reported and skipped; the others still run (exit code 1 then)."),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("points", nargs="+", type=Path, metavar="POINTS", help="point cloud files, one building each")
    from arcpro_geo.processing.cli import add_deprecated
    from arcpro_geo.processing.options import DECODINGS, RunOptions

    defaults = RunOptions.__dataclass_fields__
    p.add_argument("--model", type=Path, default=None, help="checkpoint (.safetensors); default: the shipped model")
    out = p.add_mutually_exclusive_group()
    out.add_argument("-o", "--output", type=Path, help="program file for a single input (.txt or .json)")
    out.add_argument("--out", type=Path, dest="out", metavar="DIR",
                     help="write <input stem>.json per input into this folder (created)")
    add_deprecated(out, "--out-dir", "--out", dest="out", type=Path)
    p.add_argument("--decoding", choices=DECODINGS, default=defaults["decoding"].default,
                   help="decoding strategy (default: %(default)s)")
    add_deprecated(p, "--strategy", "--decoding", dest="decoding", choices=DECODINGS)
    p.add_argument("--candidates", type=int, default=1, metavar="K",
                   help=defaults["candidates"].metadata["help"])
    p.add_argument("--beam-size", type=int, default=None, help="beam width (default: max(4, K))")
    p.add_argument("--temperature", type=float, default=1.0, help="sampling temperature")
    p.add_argument("--top-k", type=int, default=0, help="sample among the k most likely tokens (0: all)")
    p.add_argument("--top-p", type=float, default=1.0, help="nucleus sampling mass (1: off)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed")
    p.add_argument("--refine", action="store_true", help="fit heights and vertices to the points after decoding")
    p.add_argument("--height-refit", action=argparse.BooleanOptionalAction, default=True,
                   help="refit each layer's eave height and roof rise to the points over it, learning-free; kept "
                   "where it fits the points better (default: on)")
    p.add_argument("--roof-fit", action=argparse.BooleanOptionalAction, default=True,
                   help="also fit roofed parts to the points, learning-free, on the footprint (--footprint) or else on "
                   "the cloud's own outline, and keep them where the points lie closer to their surface than to the "
                   "model's program, as arcpro run does (default: on)")
    p.add_argument("--roof-fit-parts", type=int, default=defaults["roof_fit_parts"].default, metavar="N",
                   help=defaults["roof_fit_parts"].metadata["help"])
    p.add_argument("--footprint", type=Path, default=None, metavar="FILE",
                   help="the building's footprint (a GeoPackage/GeoJSON/shapefile with one polygon, or a .wkt file), "
                   "in the points' coordinates; read by footprint-conditioned models and by the roof fit (a single "
                   "input only)"),
    p.add_argument("--min-points", type=int, default=PREDICT_MIN_POINTS,
                   help="clouds with fewer points are rejected (default: %(default)s; arcpro run, which knows "
                   "each footprint, takes fewer)")
    p.add_argument("--batch-size", type=int, default=32, help="buildings decoded together")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    p.set_defaults(func=run, out=None, decoding=defaults["decoding"].default)


def read_points(path: Path):
    """(N, 3) float64 points of a file, by extension."""
    import numpy as np

    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"unsupported point file type {suffix!r} (expected one of {', '.join(SUFFIXES)})")
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    if suffix == ".npy":
        a = np.load(path, allow_pickle=False)
    elif suffix in (".xyz", ".txt"):
        a = np.loadtxt(path, ndmin=2, comments=("#", "//"))[:, :3]
    elif suffix in (".las", ".laz"):
        import laspy

        las = laspy.read(path)
        a = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])
    else:
        from arcpro_geo.o3d import open3d

        o3d = open3d()

        a = np.asarray(o3d.io.read_point_cloud(str(path)).points)
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] < 3:
        raise ValueError(f"expected N x 3 coordinates, got an array of shape {a.shape}")
    return a[:, :3]


def read_footprint_ring(path: Path):
    """The one polygon of a footprint file as a CCW ring of at most the grammar's vertex count."""
    from arcpro_geo.processing.cli import UsageError
    from arcpro_geo.refine.outline import simplify_outline

    if not path.is_file():
        raise UsageError(f"--footprint {path}: no such file")
    if path.suffix.lower() == ".wkt":
        import shapely

        try:
            polys = [shapely.from_wkt(path.read_text(encoding="utf-8").strip())]
        except (shapely.errors.GEOSException, UnicodeDecodeError) as e:
            raise UsageError(f"--footprint {path}: not a WKT polygon: {e}") from e
    else:
        from arcpro_geo.tiling.footprints import FootprintFileError, read_footprints

        try:
            polys = [f.polygon for f in read_footprints(path).footprints]
        except FootprintFileError as e:
            raise UsageError(f"--footprint: {e}") from e
    if len(polys) != 1 or polys[0].geom_type not in ("Polygon", "MultiPolygon") or polys[0].is_empty:
        raise UsageError(f"--footprint {path}: expected exactly one polygon, found "
                         f"{len(polys)} feature(s){'' if len(polys) != 1 else ' of type ' + polys[0].geom_type}")
    ring = simplify_outline(polys[0])
    if ring is None:
        raise UsageError(f"--footprint {path}: the polygon has no usable outline")
    return ring


def choice_text(choice: dict) -> str:
    """One line on which program ``Predictor``'s roof fit kept (``Prediction.roof_choice``)."""
    def m(v):
        return "no solid" if v is None else f"{v:.3f} m"

    where = "the footprint" if choice["outline"] == "footprint" else "the cloud's outline"
    if choice["roof_fit_rmse_m"] is None:
        return f"kept the model's program (no roofs could be fitted): RMSE to the points {m(choice['model_rmse_m'])}"
    fitted = f"{choice['roof_fit_parts']} fitted roof part(s) on {where}"
    if choice["source"] == "roof_fit":
        return (f"kept {fitted}: RMSE to the points {m(choice['roof_fit_rmse_m'])}, the model's program "
                f"{m(choice['model_rmse_m'])}")
    return (f"kept the model's program: RMSE to the points {m(choice['model_rmse_m'])}, {fitted} "
            f"{m(choice['roof_fit_rmse_m'])}")


def run(args) -> int:
    from arcpro_geo.processing.cli import EXIT_FATAL, EXIT_OK, EXIT_PARTIAL, UsageError

    if args.output is not None and len(args.points) != 1:
        raise UsageError("-o/--output takes a single input; use --out DIR for several")
    if args.output is not None and args.output.suffix.lower() not in (".txt", ".json"):
        raise UsageError(f"-o {args.output}: the program file must end in .txt or .json")
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out}: exists and is not a directory")
    from arcpro_geo.processing.options import check_decoding

    try:
        check_decoding(args.decoding, args.candidates, args.beam_size)
    except ValueError as e:
        raise UsageError(f"--{getattr(e, 'option', 'decoding').replace('_', '-')}: {e}") from e
    if args.min_points < 1:
        raise UsageError(f"--min-points must be >= 1, got {args.min_points}")
    from arcpro_geo.processing.options import MAX_ROOF_FIT_PARTS

    if not 1 <= args.roof_fit_parts <= MAX_ROOF_FIT_PARTS:
        raise UsageError(f"--roof-fit-parts must be in 1..{MAX_ROOF_FIT_PARTS}, got {args.roof_fit_parts}")
    if args.footprint is not None and len(args.points) != 1:
        raise UsageError("--footprint takes a single input cloud (the building it outlines)")
    ring = read_footprint_ring(args.footprint) if args.footprint is not None else None
    kind = args.decoding
    from arcpro_geo.processing.extras import require

    require("model", "gis" if any(p.suffix.lower() in GIS_SUFFIXES for p in args.points) else None)
    import torch

    from arcpro_geo.dsl import format_program, save_program
    from arcpro_geo.model.checkpoint import CheckpointError
    from arcpro_geo.model.decode import Strategy
    from arcpro_geo.model.predictor import Predictor
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        strategy = Strategy(kind, temperature=args.temperature, top_k=args.top_k, top_p=args.top_p,
                            beam_size=args.beam_size or max(4, args.candidates), candidates=args.candidates, seed=args.seed)
    except ValueError as e:
        raise UsageError(str(e)) from e
    try:
        predictor = Predictor.load(args.model, device=args.device, min_points=args.min_points)
    except CheckpointError as e:
        raise UsageError(str(e)) from e

    clouds, names, failed = [], [], 0
    for path in args.points:
        try:
            pts = read_points(path)
            reason = predictor.check_cloud(pts)
            if reason:
                raise ValueError(reason)
        except Exception as e:  # any unreadable file is reported and skipped, never fatal to the rest
            print(f"{path}: error: {e}", file=sys.stderr)
            failed += 1
            continue
        clouds.append(pts)
        names.append(path)
    if not clouds:
        return EXIT_FATAL
    if ring is not None and not predictor.uses_footprints:
        print(f"note: the model {args.model or 'shipped default'} does not read footprints; --footprint "
              + ("is used by the roof fit only" if args.roof_fit else "is ignored"), file=sys.stderr)
    preds = predictor.predict_detailed(clouds, strategy=strategy, refine=args.refine, batch_size=args.batch_size,
                                       footprints=None if ring is None else [ring], heights=args.height_refit,
                                       roof_fit=args.roof_fit, roof_fit_parts=args.roof_fit_parts)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    for path, pred in zip(names, preds):
        program = pred.program
        if args.output is not None:
            save_program(program, args.output)
        elif args.out is not None:
            save_program(program, args.out / f"{path.stem}.json")
        else:
            print(f"# {path}")
            if pred.roof_choice is not None:
                print(f"# {choice_text(pred.roof_choice)}")
            print(format_program(program))
        if pred.roof_choice is not None and (args.output is not None or args.out is not None):
            print(f"{path}: {choice_text(pred.roof_choice)}", file=sys.stderr)
    return EXIT_PARTIAL if failed else EXIT_OK
