"""``write_outputs``: every requested format from one list of records, by format name.

Writers are imported only when their format is asked for, so a run that writes CityJSON does not
load pxr or geopandas.
"""
from __future__ import annotations

import importlib
from pathlib import Path

from .records import BuildingRecord, CityMeta

#: format name -> (module, function, file name in the output folder)
FORMATS = {
    "cityjson": ("cityjson", "write_cityjson", "city.city.json"),
    "cityjsonseq": ("cityjson", "write_cityjsonseq", "city.city.jsonl"),
    "citygml": ("citygml", "write_citygml", "city.gml"),
    "usd": ("usd", "write_usd", "city.usda"),
    "gpkg": ("index", "write_gpkg", "index.gpkg"),
    "parquet": ("index", "write_parquet", "index.parquet"),
    "glb": ("mesh", "write_glb", "city.glb"),
    "obj": ("mesh", "write_obj", "city.obj"),
    "3dtiles": ("tiles3d", "write_3dtiles", "3dtiles/tileset.json"),
}


def parse_formats(spec) -> list[str]:
    """``"cityjson,usd"`` or a list -> validated, de-duplicated format names (``all`` = every one)."""
    names = [s.strip().lower() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    if "all" in names:
        return list(FORMATS)
    bad = [n for n in names if n not in FORMATS]
    if bad:
        raise ValueError(f"unknown format(s) {', '.join(bad)}; known formats: {', '.join(FORMATS)}")
    if not names:
        raise ValueError(f"no format given; known formats: {', '.join(FORMATS)}")
    return list(dict.fromkeys(names))


def write_outputs(records: list[BuildingRecord], meta: CityMeta, out_dir, formats) -> dict[str, Path]:
    """Write ``formats`` (names or a comma-separated string) into ``out_dir``; returns format ->
    the path written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}
    for name in parse_formats(formats):
        module, func, filename = FORMATS[name]
        writer = getattr(importlib.import_module(f"arcpro_geo.export.{module}"), func)
        written[name] = Path(writer(records, meta, out_dir / filename))
    return written
