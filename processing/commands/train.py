"""``arcpro train``: train the point-cloud-to-program model on online synthetic data."""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path


def register(subparsers, summary: str) -> None:
    from arcpro_geo.processing.cli import add_deprecated

    p = subparsers.add_parser(
        "train", help=summary, description=(
            "Train the ArcPro model on programs synthesised online (no dataset on disk). The config "
            "file (TOML) names a model preset ([model] preset = \"small\") with overrides and the "
            "training options ([train]); see configs/small.toml. The run directory receives "
            "config.json, log.jsonl (loss, lr, samples/s, validation), last.safetensors + "
            "last.train.pt (checkpoints, at least every checkpoint_minutes and at the end) and "
            "best.safetensors. Stop it any time (Ctrl-C / SIGTERM checkpoints first) and continue "
            "with --resume."),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", type=Path, help="training config (TOML), e.g. configs/small.toml")
    p.add_argument("--out", type=Path, default=None, help="run directory (default: runs/<config name>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from last.safetensors")
    p.add_argument("--init-from", type=Path, default=None, metavar="CHECKPOINT",
                   help="start a new run from this checkpoint's weights (same model config; fresh optimizer and "
                   "schedule; its samples count carries over), e.g. the shipped "
                   "arcpro_geo/model/weights/default.safetensors; a flat-grammar checkpoint seeds a roofed "
                   "run (its token rows are copied by name, roof tokens start fresh)")
    p.add_argument("--seed", type=int, default=None, help="data and init seed (overrides [train] seed); a warm start "
                   "needs one its checkpoint was not trained with")
    p.add_argument("--steps", type=int, default=None, help="total training steps (overrides [train] steps; sets the schedule length)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (overrides [train] threads)")
    p.add_argument("--workers", type=int, default=None, help="DataLoader worker processes (overrides [train] num_workers)")
    p.add_argument("--time-limit", type=float, default=None, metavar="MINUTES",
                   help="checkpoint and stop after this many minutes (resume later with --resume)")
    p.add_argument("--device", default=None, choices=["auto", "cpu", "cuda"], help="overrides [train] device")
    p.add_argument("--quiet", action="store_true", help="no progress bar (log.jsonl is still written)")
    add_deprecated(p, "--no-progress", "--quiet", dest="quiet", inner="store_true")
    p.add_argument("--export-fp16", nargs=2, type=Path, metavar=("CHECKPOINT", "OUT"),
                   help="instead of training: re-save CHECKPOINT with fp16 weights as OUT (for shipping, e.g. "
                   "arcpro_geo/model/weights/default.safetensors)")
    p.set_defaults(func=run)


def run(args) -> int:
    from arcpro_geo.processing.cli import EXIT_OK, UsageError

    from arcpro_geo.processing.extras import require

    require("model")
    from arcpro_geo.model.checkpoint import CheckpointError
    from arcpro_geo.model.config import load_run_config
    from arcpro_geo.model.train import train
    if args.export_fp16:
        from arcpro_geo.model.checkpoint import export_fp16

        try:
            meta = export_fp16(*args.export_fp16)
        except CheckpointError as e:
            raise UsageError(str(e)) from e
        print(f"wrote {args.export_fp16[1]} ({args.export_fp16[1].stat().st_size / 1e6:.1f} MB, step {meta.get('step')}, "
              f"{meta.get('samples_seen')} samples)")
        return EXIT_OK
    if args.config is None:
        raise UsageError("--config is required (or --export-fp16 CHECKPOINT OUT)")
    try:
        run_cfg = load_run_config(args.config)
    except ValueError as e:
        raise UsageError(str(e)) from e
    overrides = {}
    if args.steps is not None:
        overrides["steps"] = args.steps
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.threads is not None:
        overrides["threads"] = args.threads
    if args.workers is not None:
        overrides["num_workers"] = args.workers
    if args.device is not None:
        overrides["device"] = args.device
    if overrides:
        run_cfg = dataclasses.replace(run_cfg, train=dataclasses.replace(run_cfg.train, **overrides))
    out = args.out or Path("runs") / args.config.stem
    try:
        rec = train(run_cfg, out, resume=args.resume, time_limit_minutes=args.time_limit, progress=not args.quiet,
                    init_from=args.init_from)
    except (FileExistsError, FileNotFoundError, CheckpointError, ValueError) as e:
        raise UsageError(str(e)) from e
    print(f"run directory: {out}  last record: {rec}")
    return EXIT_OK
