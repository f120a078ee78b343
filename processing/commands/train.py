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
    out = args.out or (Path("runs") / args.config.stem if args.config is not None else None)
    saved = _saved_config(out) if args.resume and out is not None else None
    if args.config is None and saved is None:
        raise UsageError("--config is required (or --export-fp16 CHECKPOINT OUT; --resume --out DIR continues "
                         "the run in DIR with the configuration it was started with)")
    try:
        run_cfg = load_run_config(args.config) if args.config is not None else saved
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
    if saved is not None:
        run_cfg = _resumed_config(saved, run_cfg, out, args.config)
    try:
        rec = train(run_cfg, out, resume=args.resume, time_limit_minutes=args.time_limit, progress=not args.quiet,
                    init_from=args.init_from)
    except (FileExistsError, FileNotFoundError, CheckpointError, ValueError) as e:
        raise UsageError(str(e)) from e
    print(f"run directory: {out}  last record: {rec}")
    return EXIT_OK


#: What a resumed run may change: how it runs (threads, workers, device) and how long (steps, which
#: sets the schedule's length). Everything else, the seed above all (it fixes the data stream), is
#: the run's own.
RESUME_MAY_CHANGE = ("steps", "threads", "num_workers", "device")


def _saved_config(out: Path):
    """The configuration the run in ``out`` was started with (its ``config.json``), or None
    where it has none (then ``--config`` must say it)."""
    import json

    from arcpro_geo.model.config import RunConfig
    from arcpro_geo.processing.cli import UsageError

    path = Path(out) / "config.json"
    if not path.exists():
        return None
    try:
        return RunConfig.from_json(json.loads(path.read_text()))
    except (ValueError, KeyError, TypeError) as e:
        raise UsageError(f"--resume: {path} is not a run configuration ({e})") from e


def _differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _differences(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k} = {va!r} (the run) against {vb!r}")
    return out


def _resumed_config(saved, asked, out: Path, config: Path | None):
    """``saved`` (the run's configuration) with what a resume may change taken from ``asked`` (the
    configuration ``--config`` and the options give); a UsageError where ``asked`` differs from the
    run in anything else. A resume that took ``--config``'s seed instead of the run's would go on
    with another data stream while the log reads as one run."""
    from arcpro_geo.processing.cli import UsageError

    keep = {k: getattr(asked.train, k) for k in RESUME_MAY_CHANGE}
    want = dataclasses.replace(asked, train=dataclasses.replace(asked.train, **{k: getattr(saved.train, k)
                                                                               for k in RESUME_MAY_CHANGE}))
    diff = _differences(saved.to_json(), want.to_json())
    if diff:
        given = f"--config {config}" if config is not None else "the options"
        raise UsageError(f"--resume continues {out} with the configuration it was started with "
                         f"({Path(out) / 'config.json'}), and {given} differ from it: " + "; ".join(diff[:6])
                         + (f"; and {len(diff) - 6} more" if len(diff) > 6 else "")
                         + ". Leave out --config (and --seed), or start a new run with another --out.")
    return dataclasses.replace(saved, train=dataclasses.replace(saved.train, **keep))
