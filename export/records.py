"""What every writer takes: one ``BuildingRecord`` per footprint, and the city's ``CityMeta``.

A record carries everything a city file says about one building, whatever its verdict: buildings
that were skipped or failed still appear in every output (with their reason and no geometry), so
a user can see what is missing and why. Coordinates are CRS units (float64) throughout; each
writer decides how to keep them exact in its own format (integer transform in CityJSON, a double
translate in USD, a local origin in GLB).
"""
from __future__ import annotations

import copy
import json
import re
from dataclasses import dataclass, field
from typing import Any, Mapping

from arcpro_geo.compiler.types import BuildingModel
from arcpro_geo.dsl import Program, attributes, format_program, program_to_json

VERDICTS = ("ok", "degraded", "skipped", "failed")


@dataclass(frozen=True, eq=False)
class BuildingRecord:
    """One building as the writers see it.

    ``program`` may be given without ``model`` (a writer that needs geometry then writes none);
    when only ``model`` is given its program is used. ``fit_rmse_m`` / ``fit_p90_m`` are the
    point-to-surface fit errors in CRS units (metres for projected CRSs).
    """

    id: str
    footprint: object | None = None  # shapely Polygon in CRS units, or None
    verdict: str = "ok"
    reason: str | None = None
    model: BuildingModel | None = None
    program: Program | None = None
    fit_rmse: float | None = None
    fit_p90: float | None = None
    model_id: str | None = None
    tile: str | None = None
    source: str | None = None  # where the program came from: "model", "roof_fit" or "lod1" (docs/run.md)
    footprint_attributes: Mapping[str, Any] | None = field(default=None, compare=False, hash=False)  # OSM priors

    def __post_init__(self):
        if not isinstance(self.id, str) or not self.id:
            raise ValueError(f"building id must be a non-empty string, got {self.id!r}")
        if self.verdict not in VERDICTS:
            raise ValueError(f"building {self.id}: verdict must be one of {VERDICTS}, got {self.verdict!r}")
        if self.program is None and self.model is not None:
            object.__setattr__(self, "program", self.model.program)

    @property
    def has_geometry(self) -> bool:
        return self.model is not None and len(self.model.surfaces) > 0

    def program_attributes(self) -> dict:
        """:func:`program_attributes` of the record's program, computed once per record (a fresh
        copy each call). Every writer stores them and the roof attributes sample the program on a
        grid (about 4 ms a building), so a city written in three formats computed them four times.
        The values are kept in the record's ``__dict__``, so they travel with it when it is
        pickled (a :class:`~.stream.RecordSpool` warms them before spooling)."""
        cached = self.__dict__.get("_program_attributes")
        if cached is None:
            cached = program_attributes(self.program)
            object.__setattr__(self, "_program_attributes", cached)
        return copy.deepcopy(cached)


@dataclass(frozen=True)
class CityMeta:
    """City-level metadata: the CRS (``"EPSG:7415"`` style, or None when unknown), a title, the
    model that produced the programs, and free extra key/values (strings/numbers) for metadata."""

    crs: str | None = None
    title: str = "arcpro-geo city"
    model_id: str | None = None
    source: str | None = None
    extra: dict = field(default_factory=dict)


_EPSG = re.compile(r"^\s*EPSG\s*:\s*(\d+)\s*$", re.IGNORECASE)
_EPSG_URL = re.compile(r"/def/crs/EPSG/[^/]+/(\d+)\s*$", re.IGNORECASE)


def epsg_code(crs: str | None) -> int | None:
    """``"EPSG:7415"`` (or an OGC CRS URL) -> 7415; None for an unknown or non-EPSG CRS."""
    if not crs:
        return None
    m = _EPSG.match(crs) or _EPSG_URL.search(crs)
    return int(m.group(1)) if m else None


def crs_url(crs: str | None) -> str | None:
    """The OGC CRS URL CityJSON 2.0 wants (``https://www.opengis.net/def/crs/EPSG/0/7415``)."""
    code = epsg_code(crs)
    return None if code is None else f"https://www.opengis.net/def/crs/EPSG/0/{code}"


def crs_from_url(url: str | None) -> str | None:
    code = epsg_code(url)
    return None if code is None else f"EPSG:{code}"


#: Attribute names written for every building, in this order (see docs/formats.md).
RECORD_KEYS = ("verdict", "reason", "source", "fit_rmse", "fit_p90", "model_id", "tile")

#: The roof attributes of a program (``arcpro_geo.dsl.roofattrs``) by value type, declared once for
#: every writer: formats without lists store the per-layer lists as JSON text.
ROOF_ATTRIBUTES: dict[str, type] = {
    "roof": str, "pitch": float, "roof_type": int, "h_roof_min": float, "h_roof_max": float,
    "h_roof_50p": float, "h_roof_70p": float, "roof_n_planes": int, "slope": float, "azimuth": float,
    "roofs": list, "pitches": list, "rises": list,
}
#: Program attributes that are per-layer lists (in statement order).
LIST_ATTRIBUTES = ("heights", "roofs", "pitches", "rises")

#: CityGML 3.0 ``bldg:roofType`` code space (the SIG3D code list the codes come from).
ROOF_TYPE_CODESPACE = "https://www.sig3d.org/codelists/citygml/2.0/building/2.0/_AbstractBuilding_roofType.xml"


def program_attributes(program: Program | None) -> dict:
    """The flat program attributes (``arcpro_geo.dsl.attributes``) plus the program itself in its
    canonical text and JSON forms; empty for a building without a program."""
    if program is None:
        return {}
    out = {"program": format_program(program), "program_json": json.dumps(program_to_json(program))}
    out.update(attributes(program))
    return out


def record_attributes(record: BuildingRecord) -> dict:
    """Every attribute a writer stores for ``record``; None values are left out (they mean
    "not known", and several formats have no null)."""
    out = {k: getattr(record, k) for k in RECORD_KEYS}
    out.update(record.program_attributes())
    for k, v in (record.footprint_attributes or {}).items():
        if k not in out and isinstance(v, (str, int, float)) and not isinstance(v, bool):
            out[k] = v
    if record.footprint is not None and "footprint_area" not in out:
        out["footprint_area"] = float(record.footprint.area)
    return {k: v for k, v in out.items() if v is not None}
