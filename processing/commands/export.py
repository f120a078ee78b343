"""``arcpro export RUN_DIR --formats ...``: re-export a finished run to other city formats.

The run directory's ``programs.jsonl`` holds every building's verdict and program (docs/formats.md);
programs are recompiled, so neither the model nor the point cloud is needed.
"""
from __future__ import annotations

import argparse
from pathlib import Path

_EPILOG = """formats: cityjson, cityjsonseq, citygml, usd, gpkg, parquet, glb, obj, 3dtiles (or all)

examples:
  arcpro export runs/delft --formats cityjson,usd,gpkg
  arcpro export runs/delft --formats all --out exports/delft
"""


def register(subparsers, summary: str) -> None:
    p = subparsers.add_parser(
        "export", help=summary, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Write a finished run's buildings (RUN_DIR/programs.jsonl) to city formats: "
        "CityJSON 2.0 and CityJSONSeq (LOD2.2 solids with semantic surfaces), CityGML 3.0, a USD stage "
        "with the programs as attributes, a GeoPackage/GeoParquet index, and OBJ/GLB for viewing. "
        "Buildings without a model (skipped, failed) keep their verdict and reason.",
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a finished run directory")
    p.add_argument("--formats", required=True, help="comma-separated format names, or 'all'")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: RUN_DIR/export)")
    p.add_argument("--crs", default=None, help="CRS to record when the run has none (e.g. EPSG:7415)")
    p.set_defaults(func=_export)


def _export(args) -> int:
    import dataclasses

    from arcpro_geo.processing.cli import EXIT_OK, EXIT_PARTIAL, FatalError, UsageError

    from arcpro_geo.export.run_dir import RunDirError, iter_run
    from arcpro_geo.export.write import parse_formats, write_outputs

    try:
        formats = parse_formats(args.formats)
    except ValueError as e:
        raise UsageError(str(e)) from e
    from arcpro_geo.processing.extras import format_extras, require

    require(*format_extras(formats))
    from arcpro_geo.processing.manifest import stored_meshes

    meshes = stored_meshes(args.run_dir)  # the run's own meshes: nothing is compiled again
    try:
        records, meta = iter_run(args.run_dir, models=meshes, check_models=True)  # one building in memory at a time
        for _ in iter_run(args.run_dir, compile_models=False)[0]:  # every line checked before writing
            pass
    except RunDirError as e:
        if meshes is not None:
            meshes.close()
        raise FatalError(str(e)) from None
    if args.crs:
        meta = dataclasses.replace(meta, crs=args.crs)
    out_dir = args.out or (args.run_dir / "export")
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"--out {out_dir}: exists and is not a directory")
    from arcpro_geo.export.ecef import PlacementError

    counts = {"n": 0, "geometry": 0, "failed": 0}

    def counted():
        for r in records:
            counts["n"] += 1
            counts["geometry"] += r.model is not None
            counts["failed"] += r.verdict == "failed"
            yield r

    try:
        written = write_outputs(counted(), meta, out_dir, formats)
    except PlacementError as e:
        raise UsageError(str(e)) from None
    except RunDirError as e:
        raise FatalError(str(e)) from None
    finally:
        if meshes is not None:
            meshes.close()
    for name, path in written.items():
        print(f"{name:12s} {path}")
    failed = counts["failed"]
    print(f"{counts['n']} buildings, {counts['geometry']} with geometry, {failed} failed")
    return EXIT_PARTIAL if failed else EXIT_OK
