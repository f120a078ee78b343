"""``arcpro filter INPUT --where EXPR -o OUTPUT``: keep the buildings whose programs satisfy an
expression (docs/filter.md), in INPUT's own format, or print their ids with ``--ids``."""
from __future__ import annotations

import argparse
from pathlib import Path

_EPILOG = """examples:
  arcpro filter city.city.json --where "layers >= 2 and max_height > 20" -o tall.city.json
  arcpro filter city.usda --where "layers == 2 and layer(2).h > layer(1).h" -o stepped.usda
  arcpro filter index.gpkg --where "any(l in layers: l.children >= 2)" --ids
  arcpro filter city.city.jsonl --where 'verdict != "ok"' --ids

attributes: layers roots depth max_height ground_z footprint_area total_area vertices
  min_layer_height max_layer_height max_children verdict reason fit_rmse fit_p90 id model_id tile
layer values: root, layer(n), l.parent; fields h area perimeter depth children top base
  vertices index name parent; quantifiers any/all/count/sum/min/max(l in layers|roots|children(L): ...)
"""


def register(subparsers, summary: str) -> None:
    p = subparsers.add_parser(
        "filter", help=summary, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Select buildings by their architectural programs, read back from INPUT's own "
        "attributes: a CityJSON (.city.json) or CityJSONSeq (.city.jsonl) file, a USD stage (.usda, "
        ".usdc, .usd), a CityGML file (.gml) or the GeoPackage/GeoParquet index (.gpkg, .parquet). "
        "The output has the same format and only the matching buildings.",
    )
    p.add_argument("input", type=Path, metavar="INPUT")
    p.add_argument("--where", required=True, metavar="EXPR", help="filter expression (see docs/filter.md)")
    out = p.add_mutually_exclusive_group(required=True)
    out.add_argument("-o", "--output", type=Path, metavar="OUTPUT", help="write the matching buildings here")
    out.add_argument("--ids", action="store_true", help="print the matching ids, one per line")
    p.set_defaults(func=_filter)


def _filter(args) -> int:
    from arcpro_geo.processing.cli import EXIT_OK, FatalError, UsageError

    from arcpro_geo.export.filter import FilterError, compile_filter
    from arcpro_geo.export.filter_files import detect_format, filter_file

    try:
        expr = compile_filter(args.where)
        fmt = detect_format(args.input)
        if args.output is not None and detect_format(args.output) != fmt:
            raise UsageError(f"OUTPUT must have INPUT's format ({fmt}): {args.output}")
    except (FilterError, ValueError) as e:
        raise UsageError(str(e)) from e
    from arcpro_geo.processing.extras import FORMAT_EXTRAS, require

    require(FORMAT_EXTRAS.get(fmt))
    if not args.input.is_file():
        raise FatalError(f"{args.input}: no such file")
    try:
        ids = filter_file(args.input, expr, None if args.ids else args.output, fmt)
    except FilterError as e:
        raise UsageError(str(e)) from e
    except ValueError as e:  # UnicodeDecodeError, JSONDecodeError, a malformed document or program attribute
        raise FatalError(f"{args.input}: not a readable {fmt} file ({type(e).__name__}: {e})") from None
    except (KeyError, TypeError, AttributeError, IndexError) as e:  # valid JSON of the wrong shape
        raise FatalError(f"{args.input}: malformed {fmt} file ({type(e).__name__}: {e})") from None
    if args.ids:
        for bid in ids:
            print(bid)
    else:
        print(f"{len(ids)} buildings match; written to {args.output}")
    return EXIT_OK
