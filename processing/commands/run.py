"""``arcpro run``: points + footprints -> one LOD2 model (or a verdict) per footprint."""
from __future__ import annotations

import argparse
from pathlib import Path

_EPILOG = """examples:
  arcpro run --points a.laz b.laz --footprints bgt_pand.sqlite --points-crs EPSG:28992 --out runs/delft
  arcpro run --config job.toml --workers 2            (flags override the file's values)
  arcpro run --config job.toml --scheduler tcp://10.0.0.5:8786

The run directory holds manifest.sqlite (resume: rerun the same command after a crash or Ctrl-C),
programs.jsonl (one line per footprint), report.json and the chosen export formats.
exit codes: 0 no building failed, 1 finished with failed buildings, 2 configuration error,
3 fatal input error, 130 interrupted (resumable). See docs/run.md.
"""


def register(subparsers, summary: str) -> None:
    from arcpro_geo.processing.options import add_run_arguments

    p = subparsers.add_parser(
        "run", help=summary, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Reconstruct every building of a city. The points are assigned to the footprints, the "
        "buildings are predicted in batches by the model, their programs compiled to watertight LOD2 solids "
        "and checked against their points; every footprint ends with a verdict (ok, degraded, skipped, "
        "failed). Runs in-process, on a local process pool (--workers) or a Dask cluster (--scheduler).")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="TOML or JSON job file with any of the options below (keys = option names)")
    add_run_arguments(p)
    p.add_argument("--log-level", dest="log_level", default=argparse.SUPPRESS,
                   choices=["DEBUG", "INFO", "WARNING", "ERROR"], help="logging verbosity")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from arcpro_geo.processing.cli import UsageError
    from arcpro_geo.processing.extras import require
    from arcpro_geo.processing.options import RunConfigError, resolve_options

    require("model", "gis")  # before the options: checking them reads CRSs (pyproj)
    try:
        opts = resolve_options(vars(args), args.config)
    except RunConfigError as e:
        raise UsageError(str(e)) from e
    return execute(opts, "run")


def _killed_worker() -> type:
    """``distributed.KilledWorker`` (the Dask workers running a task kept dying), if installed."""
    try:
        from distributed.scheduler import KilledWorker

        return KilledWorker
    except ImportError:
        class _Never(Exception):
            pass

        return _Never


def execute(opts, command: str, prepared=None) -> int:
    """Run ``opts`` and map every error tier to its exit code (shared with ``arcpro demo``).

    Errors after the run started (a broken model, a crashed worker, a full disk) leave the manifest
    consistent: the message says so, and the same command resumes."""
    import sqlite3
    import sys
    from concurrent.futures.process import BrokenProcessPool

    from arcpro_geo.processing.extras import require_for_run

    require_for_run(opts.formats, opts.scheduler)
    from arcpro_geo.processing.cli import (EXIT_CONFIG, EXIT_FATAL, EXIT_INTERRUPTED, EXIT_TERMINATED,
                                           describe_os_error, terminated)
    from arcpro_geo.processing.faults import FaultSpecError
    from arcpro_geo.processing.manifest import ManifestMismatchError
    from arcpro_geo.processing.modelpass import BatchFailedError
    from arcpro_geo.processing.options import RunConfigError, check_out_dir
    from arcpro_geo.processing.predictor import ModelLoadError
    from arcpro_geo.processing.report import summary_text
    from arcpro_geo.processing.run import prepare, run_job
    from arcpro_geo.tiling import InputError, TilingConfigError

    def fail(code: int, e, resumable: bool = False) -> int:
        hint = "; what was finished is kept in the manifest: rerun the same command to resume" if resumable else ""
        print(f"arcpro {command}: error: {e}{hint}", file=sys.stderr)
        return code

    try:
        check_out_dir(opts.out)
    except RunConfigError as e:
        return fail(EXIT_CONFIG, e)
    try:
        prepared = prepared or prepare(opts)
    except ModelLoadError as e:
        return fail(EXIT_CONFIG if e.setup else EXIT_FATAL, e)
    except TilingConfigError as e:
        return fail(EXIT_CONFIG, e)
    except InputError as e:
        return fail(EXIT_FATAL, e)
    try:
        outcome = run_job(opts, prepared=prepared)
    except (ManifestMismatchError, FaultSpecError) as e:
        return fail(EXIT_CONFIG, e)
    except ConnectionError as e:
        return fail(EXIT_FATAL, e)
    except InputError as e:  # found while streaming: a truncated LAZ, no point near any footprint
        return fail(EXIT_FATAL, e)
    except BatchFailedError as e:
        return fail(EXIT_FATAL, f"stopped: {e}", resumable=True)
    except BrokenProcessPool as e:
        return fail(EXIT_FATAL, f"a worker process died ({e or 'killed'}; out of memory?)", resumable=True)
    except sqlite3.OperationalError as e:  # "database or disk is full", a locked or unwritable manifest
        full = "full" in str(e)
        return fail(EXIT_FATAL, f"{'no space left on the device' if full else 'the run manifest cannot be written'}"
                    f" ({e})", resumable=True)
    except OSError as e:
        return fail(EXIT_FATAL, describe_os_error(e), resumable=True)
    except _killed_worker() as e:
        return fail(EXIT_FATAL, f"Dask workers died running a batch ({e})", resumable=True)
    if outcome.interrupted:
        return EXIT_TERMINATED if terminated() else EXIT_INTERRUPTED
    if outcome.report is not None and not opts.quiet:
        print(summary_text(outcome.report))
    return outcome.exit_code
