"""OpenStreetMap footprints: buildings from ``.osm.pbf`` and ``.osm`` (XML) files via pyosmium.

Only building areas are read: a closed way or a multipolygon relation tagged ``building=*``
(anything but ``building=no``) or ``building:part=*`` (anything but ``no``). Landuse, parks and
every other area are not buildings and are never read. Multipolygon relations are assembled by
libosmium's area assembler, holes (inner rings) included.

Ids come from OSM: ``w<way id>`` for a way, ``r<relation id>`` for a relation (``w123``,
``r456``), so a building keeps the name it has on openstreetmap.org.

Parts (Simple 3D Buildings): a building outline that contains ``building:part`` areas is replaced
by its parts (the outline is what a 2D map draws; the parts are the 3D shape). Each part
records ``osm_part_of`` (the outline's id) and inherits the outline's tags it does not set
itself. A part that lies in no outline is kept as a footprint of its own.

Priors, kept as attributes (``None`` where the tag is missing or unreadable):
``osm_height_m`` (``height``, metres: ``12``, ``12 m``, ``40 ft``, ``40'``),
``osm_min_height_m`` (``min_height``), ``osm_levels`` (``building:levels``, float),
``osm_roof_shape`` (``roof:shape``: ``flat``, ``gabled``, ``hipped``, ...),
``osm_roof_height_m`` (``roof:height``), ``osm_roof_levels`` (``roof:levels``),
``osm_roof_angle_deg`` (``roof:angle``), ``osm_roof_orientation`` (``roof:orientation``: ``along`` /
``across``), ``osm_roof_direction_deg`` (``roof:direction``: degrees or a compass point, the bearing
the roof slopes down towards), ``osm_building`` (the building value) and ``osm_kind``
(``building`` or ``building:part``). A building the cloud does not show is modelled from them
(:mod:`processing.tags`).

The geometry is in WGS 84 (EPSG:4326, as every OSM file is); ``read_footprints`` reprojects it
to the points' CRS like any other footprint file.
"""
from __future__ import annotations

import math
import os
import re

import numpy as np
import shapely

from .errors import FootprintFileError

OSM_SUFFIXES = (".osm.pbf", ".pbf", ".osm", ".osm.bz2", ".osm.gz")
OSM_CRS = "EPSG:4326"
FEET_M = 0.3048


def is_osm_path(path: str) -> bool:
    return path.lower().endswith(OSM_SUFFIXES)


def parse_length_m(value) -> float | None:
    """An OSM length tag in metres: ``12``, ``12.5 m``, ``40 ft``, ``40'``, ``12'6"``; None if unreadable."""
    if value is None:
        return None
    text = str(value).strip().lower().replace(",", ".")
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*'\s*(?:(\d+(?:\.\d+)?)\s*\")?", text)
    if m:
        return float(m.group(1)) * FEET_M + (float(m.group(2)) * 0.0254 if m.group(2) else 0.0)
    m = re.fullmatch(r"(-?\d+(?:\.\d+)?)\s*(m|ft|feet)?", text)
    if not m:
        return None
    v = float(m.group(1)) * (FEET_M if m.group(2) in ("ft", "feet") else 1.0)
    return v if math.isfinite(v) else None


def _levels(value) -> float | None:
    try:
        v = float(str(value).strip().replace(",", "."))
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) and v >= 0 else None


#: roof:direction given as a compass point: its bearing in degrees
COMPASS = {name: i * 22.5 for i, name in enumerate(
    "N NNE NE ENE E ESE SE SSE S SSW SW WSW W WNW NW NNW".split())}


def _bearing(value) -> float | None:
    """A ``roof:direction`` in degrees clockwise from north (``135``, ``SE``); None if unreadable."""
    if value is None:
        return None
    text = str(value).strip().upper()
    if text in COMPASS:
        return COMPASS[text]
    v = _levels(text)
    return None if v is None else v % 360.0


def _angle(value) -> float | None:
    """A ``roof:angle`` in degrees, within (0, 90); None if unreadable."""
    v = _levels(str(value).strip().rstrip("°")) if value is not None else None
    return v if v is not None and 0 < v < 90 else None


def _kind(tags) -> str | None:
    b, p = tags.get("building"), tags.get("building:part")
    if p is not None and p != "no":
        return "building:part"
    if b is not None and b != "no":
        return "building"
    return None


def read_osm_frame(path: str):
    """A GeoDataFrame (EPSG:4326) of the building areas of an OSM file, one row per way/relation."""
    import geopandas
    import osmium
    from osmium.geom import WKBFactory

    if not os.path.exists(path):
        raise FootprintFileError(f"footprint file not found: {path}", path)
    wkb = WKBFactory()
    rows, geoms, bad = [], [], []
    try:
        fp = (osmium.FileProcessor(path).with_areas()
              .with_filter(osmium.filter.KeyFilter("building", "building:part")))
        for o in fp:
            if not o.is_area():
                continue
            tags = {t.k: t.v for t in o.tags}
            kind = _kind(tags)
            if kind is None:
                continue
            oid = ("w" if o.from_way() else "r") + str(o.orig_id())
            try:
                geom = shapely.from_wkb(wkb.create_multipolygon(o))
            except RuntimeError as e:  # libosmium could not assemble the rings
                bad.append(f"{oid}: {e}")
                continue
            rows.append(_attributes(oid, kind, tags))
            geoms.append(geom)
    except RuntimeError as e:
        raise FootprintFileError(f"{path}: not a readable OSM file ({e})", path) from None
    if not rows:
        extra = f"; {len(bad)} building area(s) could not be assembled, e.g. {bad[0]}" if bad else ""
        raise FootprintFileError(f"{path}: the OSM file has no building areas (no closed way or multipolygon "
                                 f"tagged building=* or building:part=*){extra}", path)
    rows, geoms = _replace_outlines_by_parts(rows, geoms)
    return geopandas.GeoDataFrame(rows, geometry=geoms, crs=OSM_CRS)


def _attributes(oid: str, kind: str, tags: dict) -> dict:
    return {
        "id": oid, "osm_kind": kind,
        "osm_building": tags.get("building") or tags.get("building:part"),
        "osm_height_m": parse_length_m(tags.get("height")),
        "osm_min_height_m": parse_length_m(tags.get("min_height")),
        "osm_levels": _levels(tags.get("building:levels")),
        "osm_roof_shape": tags.get("roof:shape"),
        "osm_roof_height_m": parse_length_m(tags.get("roof:height")),
        "osm_roof_levels": _levels(tags.get("roof:levels")),
        "osm_roof_angle_deg": _angle(tags.get("roof:angle")),
        "osm_roof_orientation": tags.get("roof:orientation"),
        "osm_roof_direction_deg": _bearing(tags.get("roof:direction")),
        "osm_part_of": None,
        "name": tags.get("name"),
    }


PRIOR_KEYS = ("osm_height_m", "osm_min_height_m", "osm_levels", "osm_roof_shape", "osm_roof_height_m",
              "osm_roof_levels", "osm_roof_angle_deg", "osm_roof_orientation", "osm_roof_direction_deg")


def _replace_outlines_by_parts(rows: list[dict], geoms: list):
    """Outlines with parts inside are dropped; their parts name them and inherit missing priors."""
    kinds = np.array([r["osm_kind"] for r in rows])
    outline_idx = np.flatnonzero(kinds == "building")
    part_idx = np.flatnonzero(kinds == "building:part")
    if part_idx.size == 0 or outline_idx.size == 0:
        return rows, geoms
    outlines = np.array([geoms[i] for i in outline_idx], dtype=object)
    tree = shapely.STRtree(outlines)
    anchors = shapely.point_on_surface(np.array([geoms[i] for i in part_idx], dtype=object))
    pi, oi = tree.query(anchors, predicate="within")
    replaced = set()
    for p, o in zip(pi.tolist(), oi.tolist()):
        part, outline = rows[part_idx[p]], rows[outline_idx[o]]
        if part["osm_part_of"] is not None:  # nested outlines: the smaller one owns the part
            if shapely.area(geoms[outline_idx[o]]) >= _area_of(rows, geoms, part["osm_part_of"]):
                continue
        part["osm_part_of"] = outline["id"]
        replaced.add(int(outline_idx[o]))
    for i in part_idx:
        owner = rows[i]["osm_part_of"]
        if owner is None:
            continue
        src = next(r for r in rows if r["id"] == owner)
        for k in PRIOR_KEYS + ("name",):
            if rows[i][k] is None:
                rows[i][k] = src[k]
    keep = [i for i in range(len(rows)) if i not in replaced]
    return [rows[i] for i in keep], [geoms[i] for i in keep]


def _area_of(rows, geoms, oid) -> float:
    return float(next(g.area for r, g in zip(rows, geoms) if r["id"] == oid))
