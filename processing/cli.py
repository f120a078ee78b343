"""The ``arcpro`` command: one entry point, one subcommand per module in ``commands/``.

Each command module defines ``register(subparsers)``, which adds its parser and sets
``func`` to a callable ``(args) -> int`` (the exit code). Heavy libraries are imported inside
those callables, so ``arcpro --help`` stays fast.

Exit codes are declared once in :data:`EXIT_CODES` (docs/cli.md is generated from it and checked
by a test). Whatever goes wrong, no traceback reaches the user: errors are printed on stderr as
``arcpro COMMAND: error: ...`` and mapped to one of those codes. A command whose optional
dependencies are not installed is a usage error that names the extra to install (``extras.py``).
"""
from __future__ import annotations

import argparse
import errno
import importlib
import logging
import os
import signal
import sqlite3
import sys

EXIT_OK, EXIT_PARTIAL, EXIT_CONFIG, EXIT_FATAL = 0, 1, 2, 3
EXIT_INTERRUPTED, EXIT_PIPE, EXIT_TERMINATED = 128 + signal.SIGINT, 128 + signal.SIGPIPE, 128 + signal.SIGTERM
EXIT_INTERNAL = 70  # sysexits.h EX_SOFTWARE

#: The one table of exit codes, used by every command (docs/cli.md shows it).
EXIT_CODES = (
    (EXIT_OK, "finished with nothing failed (degraded and skipped buildings are not failures)"),
    (EXIT_PARTIAL, "finished, but some items failed: buildings with verdict `failed` (they still have their "
                   "LOD1 fallback where one could be built), unreadable inputs of `predict`, samples without mesh"),
    (EXIT_CONFIG, "configuration or usage error: a bad option, flag or config file, an unusable output "
                  "location (`--out` is a file, not writable), an invalid program file, a run directory of "
                  "another configuration, an extra the command needs not installed (the message names it: "
                  "`pip install 'arcpro-geo[model]'`); nothing was computed"),
    (EXIT_FATAL, "fatal input or machinery error: a missing, corrupt or unusable input file (no finite "
                 "points, geographic CRS, no overlap, no usable footprint), an unreadable checkpoint, the "
                 "disk full, a crashed worker, every building of a batch failing the same way; what was "
                 "finished stays in the manifest and the same command resumes"),
    (EXIT_INTERRUPTED, "interrupted by Ctrl-C (SIGINT): stopped cleanly, rerun the same command to resume"),
    (EXIT_PIPE, "the reader of the output went away (e.g. `arcpro filter ... --ids | head`): stopped quietly"),
    (EXIT_TERMINATED, "terminated by SIGTERM: stopped cleanly like Ctrl-C, rerun the same command to resume"),
    (EXIT_INTERNAL, "internal error (a bug): the message names the exception; `--log-level DEBUG` shows the "
                    "traceback"),
)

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
    ("view", "show a run's 3D Tiles in CesiumJS, served from this machine"),
    ("bench", "quality and speed benchmarks"),
    ("qgis-plugin", "build the QGIS plugin zip (a Processing provider that drives this arcpro)"),
]


class UsageError(Exception):
    """A bad option or configuration: exit code 2, message printed without a traceback."""


class FatalError(Exception):
    """A fatal input or machinery error: exit code 3, message printed without a traceback."""


class Terminated(KeyboardInterrupt):
    """Raised by the SIGTERM handler: handled everywhere like Ctrl-C (a clean, resumable stop)."""


def exit_codes_markdown() -> str:
    """The exit-code table of docs/cli.md, generated from :data:`EXIT_CODES`."""
    rows = ["| code | meaning |", "|---|---|"]
    rows += [f"| {code} | {meaning} |" for code, meaning in EXIT_CODES]
    return "\n".join(rows)


class DeprecatedAlias(argparse.Action):
    """A hidden old spelling of an option: it still works and prints a one-line note on stderr."""

    def __init__(self, option_strings, dest, new: str, inner: str = "store", **kw):
        self.new, self.inner = new, inner
        if inner == "store_true":
            kw["nargs"] = 0
        super().__init__(option_strings, dest, help=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"arcpro: note: {option_string} is deprecated; use {self.new}", file=sys.stderr)
        setattr(namespace, self.dest, True if self.inner == "store_true" else values)


def add_deprecated(parser, old: str, new: str, dest: str, **kw) -> None:
    """Register ``old`` as a hidden deprecated alias of the option ``new`` (same ``dest``)."""
    parser.add_argument(old, action=DeprecatedAlias, new=new, dest=dest, default=argparse.SUPPRESS, **kw)


def build_parser() -> argparse.ArgumentParser:
    from arcpro_geo import __version__

    parser = argparse.ArgumentParser(
        prog="arcpro",
        description="arcpro-geo: turn city point clouds into structured, lightweight LOD2 building "
        "models. Each building is an architectural program (SetGround, then a tree of "
        "CreateLayer prisms) predicted by a learned model and compiled to a watertight mesh.",
        epilog="exit codes: " + "; ".join(f"{c} {m.split(':')[0].split(' (')[0]}" for c, m in EXIT_CODES)
        + " (docs/cli.md)",
    )
    parser.add_argument("--version", action="version", version=f"arcpro-geo {__version__}")
    parser.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                        help="logging verbosity (default: WARNING)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, summary in COMMANDS:
        try:
            mod = importlib.import_module(f"arcpro_geo.processing.commands.{name.replace('-', '_')}")
        except ModuleNotFoundError as e:
            if e.name and e.name.endswith(f"commands.{name.replace('-', '_')}"):
                continue  # command not installed in this build
            raise
        mod.register(sub, summary)
    return parser


_TERMINATED: list[int] = []


def _on_sigterm(signum, frame):
    _TERMINATED.append(signum)
    raise Terminated()


def terminated() -> bool:
    """Whether SIGTERM arrived during this command (an interrupted run then exits 143, not 130)."""
    return bool(_TERMINATED)


def _install_sigterm() -> object:
    try:
        return signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread (an embedding application): leave its handler alone
        return None


def _install_sigint() -> object:
    """Ctrl-C (SIGINT) raises KeyboardInterrupt even when the parent started us with SIGINT ignored
    (a background job of a shell, some GUI launchers): a program that drives a run (the QGIS
    plugin's Cancel) stops it with SIGINT, and the run checkpoints on it."""
    try:
        return signal.signal(signal.SIGINT, signal.default_int_handler)
    except ValueError:  # not the main thread
        return None


def _quiet_stdout() -> None:
    """After a broken pipe: send what is left of stdout to /dev/null, so that flushing at exit
    cannot raise again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def describe_os_error(e: OSError) -> str:
    """A one-line, actionable description of an OS-level failure."""
    where = f" {e.filename}" if getattr(e, "filename", None) else ""
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"no space left on the device while writing{where}: free some space and rerun the same command"
    if e.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"permission denied{':' if where else ''}{where} ({e.strerror})"
    return f"{e.strerror or e}{':' if where else ''}{where}"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level), format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_CONFIG
    command = " ".join(x for x in (args.command, getattr(args, "program_command", None),
                                   getattr(args, "bench_command", None)) if x)
    previous, previous_int = _install_sigterm(), _install_sigint()
    _TERMINATED.clear()
    resumable = args.command in ("run", "demo")

    def fail(code: int, message: str) -> int:
        print(f"arcpro {command}: error: {message}", file=sys.stderr)
        return code

    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()
        return code
    except UsageError as e:
        return fail(EXIT_CONFIG, str(e))
    except FatalError as e:
        return fail(EXIT_FATAL, str(e))
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_PIPE
    except Terminated:
        print(f"arcpro {command}: terminated (SIGTERM)" + ("; rerun the same command to resume" if resumable else ""),
              file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print(f"arcpro {command}: interrupted" + ("; rerun the same command to resume" if resumable else ""),
              file=sys.stderr)
        return EXIT_INTERRUPTED
    except sqlite3.OperationalError as e:  # "database or disk is full", "unable to open database file"
        full = "full" in str(e)
        return fail(EXIT_FATAL, f"{'no space left on the device' if full else 'database error'}: {e}"
                    + ("; free some space and rerun the same command" if full else ""))
    except OSError as e:
        return fail(EXIT_FATAL, describe_os_error(e))
    except RecursionError:
        return fail(EXIT_CONFIG, "input nested too deeply to be read")
    except Exception as e:  # a bug: still no traceback for the user, but say what and how to see more
        from .extras import from_import_error

        missing = from_import_error(e) if isinstance(e, ImportError) else None
        if missing is not None:  # an extra's module imported deep inside a command
            return fail(EXIT_CONFIG, str(missing))
        logging.getLogger(__name__).debug("internal error", exc_info=True)
        return fail(EXIT_INTERNAL, f"internal error: {type(e).__name__}: {e} (rerun with --log-level DEBUG "
                    "for the traceback)")
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if previous_int is not None:
            signal.signal(signal.SIGINT, previous_int)


if __name__ == "__main__":
    sys.exit(main())
