"""CityGML 3.0 writer and reader (xml.etree): ``bldg:Building`` with its boundary surfaces
(``con:GroundSurface`` / ``con:WallSurface`` / ``con:RoofSurface``, each an LOD2 MultiSurface of
polygons with holes) and an ``lod2Solid`` whose shell references those polygons by ``xlink:href``,
so every polygon is written once. The program and the flat attributes are generic attributes.

Coordinates are written in full CRS precision (shortest round-trip decimal), rings closed as GML
requires. A building with several disjoint parts keeps its attributes and gets one
``bldg:buildingPart`` > ``bldg:BuildingPart`` per part, each with its own boundary surfaces and
``lod2Solid`` (a ``gml:CompositeSolid`` must be one connected solid, which disjoint parts are not).
Buildings without a model keep their attributes and have no geometry.
"""
from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from arcpro_geo.compiler.types import CITY_SURFACE

from .cityjson import _components, part_id
from .read_cityjson import SEMANTIC_KIND, CityJSONSurface, program_from_attributes
from .records import LIST_ATTRIBUTES, ROOF_TYPE_CODESPACE, BuildingRecord, CityMeta, record_attributes

NS = {
    "core": "http://www.opengis.net/citygml/3.0",
    "bldg": "http://www.opengis.net/citygml/building/3.0",
    "con": "http://www.opengis.net/citygml/construction/3.0",
    "gen": "http://www.opengis.net/citygml/generics/3.0",
    "gml": "http://www.opengis.net/gml/3.2",
    "xlink": "http://www.w3.org/1999/xlink",
}
for _p, _u in NS.items():
    ET.register_namespace(_p, _u)


def _q(tag: str) -> str:
    prefix, name = tag.split(":")
    return f"{{{NS[prefix]}}}{name}"


def _sub(parent, tag: str, text: str | None = None, **attrib) -> ET.Element:
    el = ET.SubElement(parent, _q(tag), {(_q(k.replace("__", ":")) if "__" in k else k): v for k, v in attrib.items()})
    if text is not None:
        el.text = text
    return el


def gml_id(raw: str, taken: set[str]) -> str:
    """A unique NCName for ``raw`` (gml:id values must be NCNames)."""
    base = re.sub(r"[^A-Za-z0-9_.-]", "_", raw)
    if not re.match(r"[A-Za-z_]", base):
        base = "id_" + base
    name, k = base, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    taken.add(name)
    return name


def _poslist(points: np.ndarray) -> str:
    closed = np.vstack([points, points[:1]])
    return " ".join(repr(float(v)) for v in closed.ravel())


def _generic(parent, name: str, value) -> None:
    if isinstance(value, bool):
        kind, text = "gen:StringAttribute", "true" if value else "false"
    elif isinstance(value, int):
        kind, text = "gen:IntAttribute", str(value)
    elif isinstance(value, float):
        kind, text = "gen:DoubleAttribute", repr(value)
    elif isinstance(value, (list, tuple)):
        kind, text = "gen:StringAttribute", json.dumps(list(value))
    else:
        kind, text = "gen:StringAttribute", str(value)
    ga = _sub(parent, "core:genericAttribute")
    attr = _sub(ga, kind)
    _sub(attr, "gen:name", name)
    _sub(attr, "gen:value", text)


def _building(parent, record: BuildingRecord, taken: set[str]) -> None:
    bid = gml_id(record.id, taken)
    member = _sub(parent, "core:cityObjectMember")
    b = _sub(member, "bldg:Building", gml__id=bid)
    _sub(b, "gml:name", record.id)
    attrs = record_attributes(record)
    for k, v in attrs.items():
        if k != "roof_type":  # written as the standard bldg:roofType below
            _generic(b, k, v)
    if not record.has_geometry:
        _roof_type(b, attrs)
        return
    comps = _components(record.model)
    if len(comps) == 1:
        _geometry(b, record.model, comps[0], bid, taken)
        _roof_type(b, attrs)
        return
    _roof_type(b, attrs)  # before the parts: bldg:buildingPart ends the Building's sequence
    for k, comp in enumerate(comps, start=1):
        pgid = gml_id(part_id(bid, k), taken)
        part = _sub(_sub(b, "bldg:buildingPart"), "bldg:BuildingPart", gml__id=pgid)
        _sub(part, "gml:name", part_id(record.id, k))
        _geometry(part, record.model, comp, pgid, taken)


def _geometry(holder_el, m, comp: list[int], bid: str, taken: set[str]) -> None:
    """Boundary surfaces of the surfaces ``comp`` of model ``m`` and the ``lod2Solid`` whose shell
    references their polygons, under ``holder_el`` (a Building or a BuildingPart)."""
    names = [l.name for l in m.program.layers]
    poly_ids: list[str] = []
    for si in comp:
        s = m.surfaces[si]
        bound = _sub(holder_el, "core:boundary")
        surf = _sub(bound, f"con:{CITY_SURFACE[s.kind]}", gml__id=gml_id(f"{bid}_s{si}", taken))
        _sub(surf, "gml:description", f"layer {names[s.layer]}")
        for name, value in (("slope", s.slope), ("azimuth", s.azimuth)):  # roof faces, degrees
            if value is not None:
                _generic(surf, name, round(float(value), 2))
        ms = _sub(_sub(surf, "core:lod2MultiSurface"), "gml:MultiSurface")
        pid = gml_id(f"{bid}_p{si}", taken)
        poly = _sub(_sub(ms, "gml:surfaceMember"), "gml:Polygon", gml__id=pid)
        ring = _sub(_sub(poly, "gml:exterior"), "gml:LinearRing")
        _sub(ring, "gml:posList", _poslist(m.vertices[list(s.exterior)]), srsDimension="3")
        for h in s.holes:
            ring = _sub(_sub(poly, "gml:interior"), "gml:LinearRing")
            _sub(ring, "gml:posList", _poslist(m.vertices[list(h)]), srsDimension="3")
        poly_ids.append(pid)
    solid = _sub(_sub(holder_el, "core:lod2Solid"), "gml:Solid", gml__id=gml_id(f"{bid}_solid", taken))
    shell = _sub(_sub(solid, "gml:exterior"), "gml:Shell")
    for pid in poly_ids:
        _sub(shell, "gml:surfaceMember", xlink__href=f"#{pid}")


def _roof_type(b, attrs: dict) -> None:
    """``bldg:roofType`` (SIG3D code) after the space's geometry, where the schema's sequence wants it."""
    if attrs.get("roof_type") is not None:
        _sub(b, "bldg:roofType", str(int(attrs["roof_type"])), codeSpace=ROOF_TYPE_CODESPACE)


def build_citygml(records: list[BuildingRecord], meta: CityMeta) -> ET.ElementTree:
    root = ET.Element(_q("core:CityModel"))
    _sub(root, "gml:name", meta.title)
    pts = [r.model.vertices for r in records if r.has_geometry]
    if pts:
        allp = np.concatenate(pts)
        attrs = {"srsDimension": "3"}
        if meta.crs:
            attrs["srsName"] = meta.crs
        env = _sub(_sub(root, "gml:boundedBy"), "gml:Envelope", **attrs)
        _sub(env, "gml:lowerCorner", " ".join(repr(float(v)) for v in allp.min(0)))
        _sub(env, "gml:upperCorner", " ".join(repr(float(v)) for v in allp.max(0)))
    taken: set[str] = set()
    for r in records:
        _building(root, r, taken)
    return ET.ElementTree(root)


def _inner(root: ET.Element) -> str:
    """The indented text of ``root``'s children, as they are inside a whole indented document:
    what lies between its start tag and ``\n</core:CityModel>``."""
    ET.indent(root, space=" ")
    text = ET.tostring(root, encoding="unicode")
    return text[text.index(">") + 1:text.rindex("\n</core:CityModel>")]


def citygml_chunks(records, meta: CityMeta, summary=None, tmp_dir=None):
    """The text of ``build_citygml``'s document (indented, with its XML declaration), one building
    at a time: the root's namespace declarations (every one the document uses, sorted by prefix,
    as ElementTree writes them) and the envelope come from the city's summary, each building is
    indented in a root of its own and its text appended."""
    from .stream import prepared

    records, summary, spool = prepared(records, summary, tmp_dir)
    try:
        used = {"core", "gml"} | ({"bldg", "gen"} if summary.n else set()) | ({"con", "xlink"} if summary.n_modelled else set())
        yield "<?xml version='1.0' encoding='utf-8'?>\n<core:CityModel" + "".join(
            f' xmlns:{p}="{NS[p]}"' for p in sorted(used)) + ">"
        head = ET.Element(_q("core:CityModel"))
        _sub(head, "gml:name", meta.title)
        if summary.v_lo is not None:
            attrs = {"srsDimension": "3"}
            if meta.crs:
                attrs["srsName"] = meta.crs
            env = _sub(_sub(head, "gml:boundedBy"), "gml:Envelope", **attrs)
            _sub(env, "gml:lowerCorner", " ".join(repr(float(v)) for v in summary.v_lo))
            _sub(env, "gml:upperCorner", " ".join(repr(float(v)) for v in summary.v_hi))
        yield _inner(head)
        taken: set[str] = set()
        for r in records:
            root = ET.Element(_q("core:CityModel"))
            _building(root, r, taken)
            yield _inner(root)
        yield "\n</core:CityModel>"
    finally:
        if spool is not None:
            spool.close()


def write_citygml(records: list[BuildingRecord], meta: CityMeta, path, *, summary=None) -> Path:
    """Write a CityGML 3.0 file (``*.gml``), one building at a time (:func:`citygml_chunks`; the
    document ``build_citygml`` makes, indented)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "w", encoding="utf-8") as f:
        for chunk in citygml_chunks(records, meta, summary, path.parent):
            f.write(chunk)
    tmp.replace(path)
    return path


def _value(attr: ET.Element):
    text = attr.find(_q("gen:value")).text or ""
    tag = attr.tag.split("}")[1]
    if tag == "IntAttribute":
        return int(text)
    if tag == "DoubleAttribute":
        return float(text)
    return text


def _ring(el: ET.Element) -> np.ndarray:
    v = np.array(el.find(_q("gml:posList")).text.split(), dtype=np.float64).reshape(-1, 3)
    return v[:-1]


def read_citygml(path) -> list[dict]:
    """Buildings of a file written by ``write_citygml``: dicts with ``id``, ``attributes``,
    ``program`` and ``surfaces`` (``CityJSONSurface`` values, CRS units; the parts' too, in part
    order), ``solid_refs`` and ``parts`` (the BuildingPart names)."""
    root = ET.parse(path).getroot()
    out = []
    for b in root.iter(_q("bldg:Building")):
        attrs = {}
        parts = [p for bp in b.findall(_q("bldg:buildingPart")) for p in bp.findall(_q("bldg:BuildingPart"))]
        for ga in b.findall(_q("core:genericAttribute")):
            for attr in ga:
                attrs[attr.find(_q("gen:name")).text] = _value(attr)
        for key in LIST_ATTRIBUTES:
            if isinstance(attrs.get(key), str):
                attrs[key] = json.loads(attrs[key])
        rt = b.find(_q("bldg:roofType"))
        if rt is not None:
            attrs["roof_type"] = int(rt.text)
        surfaces = []
        for bound in [x for holder in (b, *parts) for x in holder.findall(_q("core:boundary"))]:
            for surf in bound:
                kind = SEMANTIC_KIND[surf.tag.split("}")[1]]
                desc = surf.find(_q("gml:description"))
                layer = desc.text.split()[-1] if desc is not None else None
                for poly in surf.iter(_q("gml:Polygon")):
                    ext = _ring(poly.find(_q("gml:exterior")).find(_q("gml:LinearRing")))
                    holes = tuple(_ring(i.find(_q("gml:LinearRing"))) for i in poly.findall(_q("gml:interior")))
                    surfaces.append(CityJSONSurface(kind, layer, ext, holes))
        refs = [m.get(_q("xlink:href")) for m in b.iter(_q("gml:surfaceMember")) if m.get(_q("xlink:href"))]
        out.append({"id": b.find(_q("gml:name")).text, "gml_id": b.get(_q("gml:id")), "attributes": attrs,
                    "program": program_from_attributes(attrs), "surfaces": surfaces, "solid_refs": refs,
                    "parts": [p.find(_q("gml:name")).text for p in parts]})
    return out
