"""``write_outputs``: every requested format from one stream of records, by format name.

Writers are imported only when their format is asked for, so a run that writes CityJSON does not
load pxr or geopandas. The records may be a list or any iterable in footprint order: they are
read once for the city's summary (:class:`~.stream.CitySummary`: extent, origins, id checks),
spooled to a temporary file when they can be read only once, then once more per format; the
streamed writers hold one building at a time (docs/formats.md, "Streaming").
"""
from __future__ import annotations

import importlib
import inspect
from pathlib import Path

from .records import BuildingRecord, CityMeta
from .stream import prepared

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
    the path written. ``records``: a list or any iterable of records (a one-shot iterator is
    spooled to a temporary file in ``out_dir``, deleted at the end)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = parse_formats(formats)
    records, summary, spool = prepared(records, dir=out_dir)  # every record read (and checked) before writing
    try:
        written = {}
        for name in names:
            module, func, filename = FORMATS[name]
            writer = getattr(importlib.import_module(f"arcpro_geo.export.{module}"), func)
            kw = {"summary": summary} if "summary" in inspect.signature(writer).parameters else {}
            written[name] = Path(writer(records, meta, out_dir / filename, **kw))
        return written
    finally:
        if spool is not None:
            spool.close()
