"""The ``arcpro`` command: one entry point, one subcommand per module in ``commands/``.

Each command module defines ``register(subparsers)``, which adds its parser and sets
``func`` to a callable ``(args) -> int`` (the exit code). Heavy libraries are imported inside
those callables, so ``arcpro --help`` stays fast.

Exit codes: 0 all ok, 1 finished with per-building failures, 2 configuration/usage error,
3 fatal input error.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

EXIT_OK, EXIT_PARTIAL, EXIT_CONFIG, EXIT_FATAL = 0, 1, 2, 3

#: (module under arcpro_geo.processing.commands, one-line summary) in help order.
COMMANDS = [
    ("demo", "synthesise a small city and run the whole job on it (the built-in default)"),
    ("run", "reconstruct every building of a city: points + footprints -> LOD2 models"),
    ("predict", "predict programs for single-building point clouds"),
    ("program", "check, show, convert, compile and render program files"),
    ("synth", "write synthetic training samples (program, points, mesh)"),
    ("train", "train the point-cloud-to-program model"),
    ("export", "re-export a finished run to other formats"),
    ("filter", "select buildings by program attributes"),
    ("bench", "quality and speed benchmarks"),
]


class UsageError(Exception):
    """A bad option or configuration: exit code 2, message printed without a traceback."""


def build_parser() -> argparse.ArgumentParser:
    from arcpro_geo import __version__

    parser = argparse.ArgumentParser(
        prog="arcpro",
        description="arcpro-geo: turn city point clouds into structured, lightweight LOD2 building "
        "models. Each building is an architectural program (SetGround, then a tree of "
        "CreateLayer prisms) predicted by a learned model and compiled to a watertight mesh.",
    )
    parser.add_argument("--version", action="version", version=f"arcpro-geo {__version__}")
    parser.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                        help="logging verbosity (default: WARNING)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, summary in COMMANDS:
        try:
            mod = importlib.import_module(f"arcpro_geo.processing.commands.{name}")
        except ModuleNotFoundError as e:
            if e.name and e.name.endswith(f"commands.{name}"):
                continue  # command not installed in this build
            raise
        mod.register(sub, summary)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level), format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_CONFIG
    try:
        return int(args.func(args) or 0)
    except UsageError as e:
        print(f"arcpro {args.command}: error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
