"""Footprint reader: GeoJSON, GeoPackage, Shapefile, GeoParquet, SQLite/SpatiaLite, OpenStreetMap.

Policies (documented in docs/tiling.md):
- ids: ``id_field`` if given (must exist, be non-empty and unique), else the first of
  ``AUTO_ID_FIELDS`` present that is non-empty (no null, NaN or blank value) and unique, else the
  feature index. Ids are strings.
- features with NaN/inf coordinates are rejected (``nonfinite_coordinates``).
- invalid polygons are repaired with ``shapely.make_valid``; the repair is recorded on the
  footprint. Features with no usable polygon are rejected with a reason code.
- MultiPolygons: parts that run along each other within ``merge_m`` (0.05 m) for at least 0.5 m
  (one building's pieces that a union left apart, e.g. the ground surfaces of its building parts)
  are first merged into one polygon; of what stays apart, ``multipolygon="largest"`` keeps the largest
  part (recording what was dropped); ``"split"`` makes one footprint per part with ids ``<id>#<k>``.
- holes are kept (courtyard points are not the building's); z coordinates are dropped.
- everything is reprojected to the cloud's CRS with pyproj.
- OpenStreetMap files (``.osm.pbf``, ``.osm``) are read by ``osm.read_osm_frame``: building
  areas only, ids ``w123`` / ``r456``, priors as attributes (see osm.py).
"""
from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyproj
import shapely

from .crs import crs_name, parse_crs, reproject_geometries, same_crs
from .errors import FootprintFileError, TilingConfigError
from .types import Footprint, RejectedFootprint

#: Parts of a footprint closer than this (m) are one polygon (``merge_close_parts``).
MULTIPOLYGON_MERGE_M = 0.05
#: ... where they run along each other for at least this long (m): a corner contact is no wall.
MERGE_MIN_CONTACT_M = 0.5

log = logging.getLogger(__name__)

#: Attribute names tried, in order, when no id field is given (BGT/BAG, CityJSON, OSM, generic).
AUTO_ID_FIELDS = ("id", "identificatie", "gml_id", "identificatiebagpnd", "building_id", "osm_id", "fid", "ID")


@dataclass(frozen=True)
class FootprintSet:
    """Footprints in file order plus the features that were rejected, in one CRS."""

    path: str
    layer: str | None
    id_field: str | None  # None when ids are feature indices
    crs: str | None  # CRS of the footprints after reprojection
    source_crs: str | None  # CRS as read (before reprojection)
    source_bounds: tuple[float, float, float, float] | None  # in source_crs
    footprints: tuple[Footprint, ...]
    rejected: tuple[RejectedFootprint, ...]

    @property
    def bounds(self) -> tuple[float, float, float, float] | None:
        if not self.footprints:
            return None
        return tuple(float(v) for v in shapely.total_bounds([f.polygon for f in self.footprints]))


def read_footprints(path, *, layer: str | None = None, id_field: str | None = None,
                    target_crs: pyproj.CRS | None = None, source_crs: str | None = None,
                    multipolygon: str = "largest", min_area_m2: float = 1.0,
                    merge_m: float = MULTIPOLYGON_MERGE_M) -> FootprintSet:
    """Read, repair and reproject footprints; raises ``FootprintFileError`` for unusable files."""
    path = os.fspath(path)
    gdf, layer = _read_frame(path, layer)
    if len(gdf) == 0:
        raise FootprintFileError(f"{path}: the footprint file{_layer_note(layer)} has no features", path)
    crs = parse_crs(source_crs, option="footprints_crs") if source_crs else (
        pyproj.CRS.from_user_input(gdf.crs) if gdf.crs is not None else None)
    if crs is None and target_crs is not None:
        log.warning("%s: footprints have no CRS; assuming the points' CRS %s", path, crs_name(target_crs))
        crs = target_crs
    geoms = shapely.force_2d(np.asarray(gdf.geometry.values, dtype=object))
    valid_geoms = geoms[~shapely.is_missing(geoms) & ~shapely.is_empty(geoms)]
    valid_geoms = valid_geoms[[bool(np.isfinite(shapely.get_coordinates(g)).all()) for g in valid_geoms]]
    source_bounds = tuple(float(v) for v in shapely.total_bounds(valid_geoms)) if len(valid_geoms) else None
    reprojected = False
    if target_crs is not None and crs is not None and not same_crs(crs, target_crs):
        geoms = reproject_geometries(geoms, crs, target_crs)
        reprojected = True
    out_crs = target_crs if target_crs is not None else crs
    ids, id_used = _ids(gdf, id_field, path)
    columns = [c for c in gdf.columns if c != gdf.geometry.name]
    records = gdf[columns].to_dict("records")
    footprints: list[Footprint] = []
    rejected: list[RejectedFootprint] = []
    note = f"reprojected {crs_name(crs)} -> {crs_name(target_crs)}" if reprojected else None
    area = _area_function(out_crs)
    if out_crs is not None and out_crs.is_geographic:
        merge_m = 0.0  # a gap in metres means nothing in degrees (a run reprojects to the points' metres first)
    for i, (fid, geom, rec) in enumerate(zip(ids, geoms, records)):
        parts, repairs, reason = _polygons(geom, multipolygon, min_area_m2, area, merge_m)
        if reason is not None:
            rejected.append(RejectedFootprint(fid, i, reason[0], reason[1]))
            continue
        attrs = {k: _plain(v) for k, v in rec.items()}
        extra = (note,) if note else ()
        if len(parts) == 1:
            footprints.append(Footprint(fid, parts[0], crs_name(out_crs), i, tuple(repairs) + extra, attrs))
        else:
            for k, part in enumerate(parts, start=1):
                rep = tuple(repairs) + (f"multipolygon split: part {k} of {len(parts)}",) + extra
                footprints.append(Footprint(f"{fid}#{k}", part, crs_name(out_crs), i, rep, attrs))
    return FootprintSet(path, layer, id_used, crs_name(out_crs), crs_name(crs), source_bounds,
                        tuple(footprints), tuple(rejected))


def _read_frame(path: str, layer: str | None):
    import pyogrio

    if not os.path.exists(path):
        raise FootprintFileError(f"footprint file not found: {path}", path)
    from .osm import is_osm_path, read_osm_frame

    if is_osm_path(path):
        if layer is not None:
            raise TilingConfigError(f"tiling: option footprint_layer (--footprint-layer): {path} is an OpenStreetMap "
                                    "file, which has no layers (its building areas are read)")
        return read_osm_frame(path), None
    try:
        if path.lower().endswith((".parquet", ".geoparquet")):
            import geopandas

            return geopandas.read_parquet(path), layer
        layers = pyogrio.list_layers(path)
        if layer is None and len(layers) > 1:
            poly = [str(n) for n, t in layers if t is None or "polygon" in str(t).lower()]
            if len(poly) != 1:
                names = ", ".join(str(n) for n, _ in layers)
                raise FootprintFileError(f"{path} has several layers ({names}); choose one with --footprint-layer "
                                         "(footprint_layer)", path)
            layer = poly[0]
        if layer is not None and layer not in [str(n) for n, _ in layers]:
            names = ", ".join(str(n) for n, _ in layers)
            raise TilingConfigError(f"tiling: option footprint_layer (--footprint-layer): {path} has no layer "
                                    f"{layer!r}; layers: {names}")
        return pyogrio.read_dataframe(path, layer=layer), layer
    except (pyogrio.errors.DataSourceError, pyogrio.errors.DataLayerError, OSError, ValueError) as e:
        if isinstance(e, TilingConfigError):
            raise
        raise FootprintFileError(f"{path}: not a readable footprint file ({e})", path) from None


def _layer_note(layer: str | None) -> str:
    return f" (layer {layer!r})" if layer else ""


def _ids(gdf, id_field: str | None, path: str) -> tuple[list[str], str | None]:
    if id_field is not None:
        if id_field not in gdf.columns:
            raise TilingConfigError(f"tiling: option id_field: {path} has no field {id_field!r}; "
                                    f"fields: {', '.join(map(str, gdf.columns))}")
        col = gdf[id_field]
        empty = _empty_ids(col)
        if empty.any():
            raise FootprintFileError(f"{path}: id field {id_field!r} is empty for feature "
                                     f"{int(np.flatnonzero(empty)[0])}", path)
        dup = col[col.duplicated()]
        if len(dup):
            raise FootprintFileError(f"{path}: id field {id_field!r} is not unique (e.g. {dup.iloc[0]!r})", path)
        return [_id_str(v) for v in col], id_field
    for name in AUTO_ID_FIELDS:
        if name in gdf.columns:
            col = gdf[name]
            empty = _empty_ids(col)
            if empty.any():  # like a null id: the field cannot name every building
                log.warning("%s: field %r is empty for feature %d, so it is not used as the id (name a field with "
                            "--id-field to make this an error)", path, name, int(np.flatnonzero(empty)[0]))
                continue
            if not col.duplicated().any():
                return [_id_str(v) for v in col], name
    return [str(i) for i in range(len(gdf))], None


def _empty_ids(col) -> np.ndarray:
    """Null, NaN, empty or blank ids (a building needs a name in every output format)."""
    return (col.isna() | col.map(lambda v: isinstance(v, str) and not v.strip())).to_numpy(dtype=bool)


def _id_str(v) -> str:
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return str(v)


def _area_function(crs: pyproj.CRS | None):
    """Area in m2: planar in a projected (or unknown) CRS, geodesic in a geographic one."""
    if crs is not None and crs.is_geographic:
        geod = (crs.get_geod() or pyproj.Geod(ellps="WGS84"))
        return lambda g: abs(geod.geometry_area_perimeter(g)[0])
    return lambda g: float(g.area)


def merge_close_parts(parts: list, merge_m: float, min_contact_m: float = MERGE_MIN_CONTACT_M) -> list:
    """``parts`` (polygons) with those that run along each other within ``merge_m`` for at least
    ``min_contact_m`` merged. A merged group is the union of its parts and of their morphological
    closing by ``merge_m`` (dilated by half of it, eroded back): the gaps between them are bridged
    and nothing of a part is lost, but dust (pieces the union leaves that are smaller than a
    ``merge_m`` square). Parts that meet at a corner only (a bow tie's two halves) stay apart."""
    if len(parts) < 2 or merge_m <= 0:
        return parts
    grown = [shapely.buffer(p, merge_m, join_style="mitre") for p in parts]
    group = list(range(len(parts)))

    def root(k):
        while group[k] != k:
            k = group[k]
        return k

    for a in range(len(parts)):
        for b in range(a + 1, len(parts)):
            if shapely.distance(parts[a], parts[b]) < merge_m:
                # two outlines along each other for a length L overlap, grown by merge_m, in a strip
                # at least merge_m wide: area >= L * merge_m; a corner contact gives ~4 merge_m^2
                if shapely.intersection(grown[a], grown[b]).area >= min_contact_m * merge_m:
                    group[root(b)] = root(a)
    out = []
    half = merge_m / 2
    for g in sorted({root(k) for k in range(len(parts))}):
        members = [parts[k] for k in range(len(parts)) if root(k) == g]
        if len(members) == 1:
            out.append(members[0])
            continue
        closed = shapely.buffer(shapely.buffer(shapely.union_all(members), half, join_style="mitre"), -half,
                                join_style="mitre")
        pieces = [p for p in _polygon_parts(shapely.union_all([*members, closed])) if p.area > 0]
        out.extend([p for p in pieces if p.area >= merge_m ** 2] or pieces)
    return out


def _polygons(geom, multipolygon: str, min_area_m2: float, area=lambda g: float(g.area),
              merge_m: float = 0.0):
    """(parts, repairs, None) or ([], [], (reason, message)) for one input geometry."""
    if geom is None or shapely.is_missing(geom) or geom.is_empty:
        return [], [], ("empty_geometry", "the feature has no geometry")
    coords = shapely.get_coordinates(geom)
    if not np.isfinite(coords).all():
        k = int(np.flatnonzero(~np.isfinite(coords).all(axis=1))[0])
        return [], [], ("nonfinite_coordinates", f"vertex {k} of the {geom.geom_type} is not finite "
                        f"({float(coords[k, 0])}, {float(coords[k, 1])})")
    repairs: list[str] = []
    if not geom.is_valid:
        why = shapely.is_valid_reason(geom)
        geom = shapely.make_valid(geom)
        repairs.append(f"make_valid: {why}")
    parts = [p for p in _polygon_parts(geom) if p.area > 0]
    if not parts:
        reason = "invalid_unrepairable" if repairs else "not_polygonal"
        return [], [], (reason, f"no polygon area in a {geom.geom_type}" + (f" after {repairs[0]}" if repairs else ""))
    if len(parts) > 1 and merge_m > 0:
        merged = merge_close_parts(parts, merge_m)
        if len(merged) < len(parts):
            repairs.append(f"multipolygon: {len(parts)} parts within {merge_m:g} m of each other merged into "
                           f"{len(merged)}")
            parts = merged
    parts.sort(key=lambda p: -p.area)
    if len(parts) > 1 and multipolygon == "largest":
        dropped = sum(area(p) for p in parts[1:])
        repairs.append(f"multipolygon: kept the largest of {len(parts)} parts, dropped {dropped:.2f} m2")
        parts = parts[:1]
    kept = [shapely.orient_polygons(p) for p in parts if area(p) >= min_area_m2]
    if not kept:
        return [], [], ("too_small", f"area {area(parts[0]):.3f} m2 is below min_area_m2={min_area_m2}")
    return kept, repairs, None


def _polygon_parts(geom) -> list:
    if isinstance(geom, shapely.Polygon):
        return [geom]
    if isinstance(geom, (shapely.MultiPolygon, shapely.GeometryCollection)):
        return [p for g in geom.geoms for p in _polygon_parts(g)]
    return []


def _plain(v: Any) -> Any:
    """A JSON-friendly Python value for an attribute (numpy scalars, NaN, timestamps)."""
    if v is None:
        return None
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (str, int, float, bool)):
        return v
    try:
        import pandas as pd

        if pd.isna(v):
            return None
    except (TypeError, ValueError):
        pass
    return str(v)
