"""The building index: one row per building (footprint polygon, id, verdict, reason, program text
and the flat program attributes) as a GeoPackage or GeoParquet in the run's CRS, so QGIS users can
style and query the city by program attributes without reading any 3D file.

Lists cannot be columns in a GeoPackage, so ``heights`` and the per-layer roof lists (``roofs``,
``pitches``, ``rises``) are stored as JSON text; counts are
nullable integers (missing for buildings without a program), measures are floats (NaN = missing).
"""
from __future__ import annotations

import json
from pathlib import Path

from arcpro_geo.dsl import program_to_json

from .records import LIST_ATTRIBUTES, ROOF_ATTRIBUTES, BuildingRecord, CityMeta

INT_COLUMNS = ("layers", "roots", "depth", "vertices", "max_children",
               *(k for k, t in ROOF_ATTRIBUTES.items() if t is int))
FLOAT_COLUMNS = ("ground_z", "max_height", "footprint_area", "total_area", "min_layer_height",
                 "max_layer_height", "fit_rmse", "fit_p90", *(k for k, t in ROOF_ATTRIBUTES.items() if t is float))
TEXT_COLUMNS = ("id", "verdict", "reason", "model_id", "tile", *(k for k, t in ROOF_ATTRIBUTES.items() if t is str),
                "program", "program_json", *LIST_ATTRIBUTES)
_N_LEAD_TEXT = 5 + sum(t is str for t in ROOF_ATTRIBUTES.values())  # text columns before the numbers
LAYER = "buildings"


def _footprint(record: BuildingRecord):
    if record.footprint is not None:
        return record.footprint
    if record.program is not None:
        from shapely.geometry import Polygon
        from shapely.ops import unary_union

        return unary_union([Polygon(l.contour) for l in record.program.roots()])
    return None


def _row(record: BuildingRecord) -> dict:
    a = record.program_attributes()
    row = {k: None for k in (*TEXT_COLUMNS, *INT_COLUMNS, *FLOAT_COLUMNS)}
    row.update({k: a[k] for k in (*INT_COLUMNS, *FLOAT_COLUMNS) if k in a})
    row.update({k: a[k] for k, t in ROOF_ATTRIBUTES.items() if t is str and k in a})
    row.update(id=record.id, verdict=record.verdict, reason=record.reason, model_id=record.model_id, tile=record.tile,
               fit_rmse=record.fit_rmse, fit_p90=record.fit_p90)
    if record.program is not None:
        row.update(program=a["program"], program_json=json.dumps(program_to_json(record.program)),
                   **{k: json.dumps(a[k]) for k in LIST_ATTRIBUTES})
    return row


def index_frame(records: list[BuildingRecord], meta: CityMeta):
    """The index as a GeoDataFrame (geometry: the footprint, in ``meta.crs``)."""
    import geopandas as gpd
    import pandas as pd

    rows = [_row(r) for r in records]
    df = pd.DataFrame(rows, columns=[*TEXT_COLUMNS[:_N_LEAD_TEXT], *INT_COLUMNS, *FLOAT_COLUMNS,
                                     *TEXT_COLUMNS[_N_LEAD_TEXT:]])
    for c in INT_COLUMNS:
        df[c] = df[c].astype("Int64")
    for c in FLOAT_COLUMNS:
        df[c] = df[c].astype("float64")
    return gpd.GeoDataFrame(df, geometry=[_footprint(r) for r in records], crs=meta.crs)


#: rows written to the GeoPackage per append (what the index writer holds at a time)
GPKG_CHUNK = 1000


def _layer_geometry(records) -> tuple[str, bool | None]:
    """The layer geometry type and ``promote_to_multi`` that pyogrio infers for the whole index
    (``pyogrio.geopandas.write_dataframe`` for a GeoPackage), from one pass over the footprints,
    so that the index written in chunks gets the layer a single write would."""
    types, has_z, n = set(), False, 0
    for r in records:
        n += 1
        g = _footprint(r)
        if g is not None:
            types.add(g.geom_type)
            if not g.is_empty:
                has_z = has_z or g.has_z
    if not n:
        return "Unknown", None
    gtype, promote = "Unknown", None
    if len(types) == 1:
        gtype = next(iter(types))
    elif types == {"Polygon", "MultiPolygon"}:
        gtype, promote = "MultiPolygon", True
    if has_z and gtype != "Unknown":
        gtype = f"{gtype} Z"
    return gtype, promote


def _chunks(records, size: int):
    chunk = []
    for r in records:
        chunk.append(r)
        if len(chunk) == size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


def write_gpkg(records: list[BuildingRecord], meta: CityMeta, path, *, summary=None) -> Path:
    """Write the index as a GeoPackage (layer ``buildings``), :data:`GPKG_CHUNK` rows at a time
    (``records``: a list or any iterable; a one-shot iterator is spooled, see :mod:`.stream`)."""
    import pyogrio

    from .stream import prepared

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.gpkg")
    tmp.unlink(missing_ok=True)
    records, summary, spool = prepared(records, summary, path.parent)
    try:
        gtype, promote = _layer_geometry(records)
        wrote = False
        for chunk in _chunks(records, GPKG_CHUNK):
            pyogrio.write_dataframe(index_frame(chunk, meta), tmp, layer=LAYER, driver="GPKG", append=wrote,
                                    geometry_type=gtype, promote_to_multi=promote)
            wrote = True
            del chunk  # before the next one is gathered
        if not wrote:  # an empty city: the empty layer a single write makes
            index_frame([], meta).to_file(tmp, layer=LAYER, driver="GPKG", engine="pyogrio")
    finally:
        if spool is not None:
            spool.close()
    tmp.replace(path)
    return path


#: rows per GeoParquet row group (what the index writer holds at a time)
PARQUET_ROW_GROUP = 5000


def _parquet_schema(records, meta: CityMeta):
    """The arrow schema (with its pandas and GeoParquet metadata) that ``to_parquet`` of the whole
    index would write, from one pass over the records: a column is typed where any building has a
    value (else arrow's null type), the GeoParquet ``bbox`` and ``geometry_types`` are the city's,
    the pandas index runs over every row. Made from a frame of one representative record per
    column, then the city-wide values put in."""
    import numpy as np
    from geopandas.io.arrow import _geopandas_to_arrow

    reps, covered, n, types, lo, hi = [], set(), 0, set(), None, None
    for r in records:
        n += 1
        row = _row(r)
        new = {k for k, v in row.items() if v is not None} - covered
        if new or not reps:
            reps.append(r)
            covered |= new
        g = _footprint(r)
        if g is not None and not g.is_empty:
            types.add(g.geom_type)
            b = np.asarray(g.bounds)
            lo = b[:2] if lo is None else np.minimum(lo, b[:2])
            hi = b[2:] if hi is None else np.maximum(hi, b[2:])
    table = _geopandas_to_arrow(index_frame(reps, meta))
    md = dict(table.schema.metadata)
    pandas_md = json.loads(md[b"pandas"])
    for ix in pandas_md.get("index_columns", []):
        if isinstance(ix, dict) and ix.get("kind") == "range":
            ix["start"], ix["stop"], ix["step"] = 0, n, 1
    md[b"pandas"] = json.dumps(pandas_md).encode("utf8")
    geo = json.loads(md[b"geo"])
    col = geo["columns"][geo["primary_column"]]
    col["geometry_types"] = sorted(types)
    if lo is not None:
        col["bbox"] = [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])]
    else:
        col.pop("bbox", None)
    md[b"geo"] = json.dumps(geo).encode("utf-8")
    return table.schema.with_metadata(md)


def write_parquet(records: list[BuildingRecord], meta: CityMeta, path, *, summary=None) -> Path:
    """Write the index as GeoParquet, one row group of :data:`PARQUET_ROW_GROUP` rows at a time
    (the schema and the file metadata from a first pass over the records, see
    :func:`_parquet_schema`)."""
    import pyarrow.parquet as pq
    from geopandas.io.arrow import _geopandas_to_arrow

    from .stream import prepared

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    records, summary, spool = prepared(records, summary, path.parent)
    try:
        schema = _parquet_schema(records, meta)
        with pq.ParquetWriter(tmp, schema, compression="snappy") as writer:
            for chunk in _chunks(records, PARQUET_ROW_GROUP):
                table = _geopandas_to_arrow(index_frame(chunk, meta))
                writer.write_table(table.replace_schema_metadata(None).cast(schema.remove_metadata())
                                   .replace_schema_metadata(schema.metadata))
                del chunk, table
    finally:
        if spool is not None:
            spool.close()
    tmp.replace(path)
    return path


def read_index(path):
    """Read an index written by ``write_gpkg`` or ``write_parquet`` (a GeoDataFrame)."""
    import geopandas as gpd

    path = Path(path)
    if path.suffix.lower() in (".parquet", ".geoparquet"):
        return gpd.read_parquet(path)
    return gpd.read_file(path, layer=LAYER, engine="pyogrio")
