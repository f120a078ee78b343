"""Read our CityJSON / CityJSONSeq files back: per building its attributes, its program (from the
``program_json`` attribute, else the canonical ``program`` text) and its surfaces in CRS units.

Also the subset operation the filter needs: keep some buildings of a document and re-index the
vertices so that none is left unused.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from arcpro_geo.dsl import Program, parse_program, program_from_json

from .records import crs_from_url

SEMANTIC_KIND = {"GroundSurface": 0, "WallSurface": 1, "RoofSurface": 2}


@dataclass(frozen=True, eq=False)
class CityJSONSurface:
    kind: int  # GROUND / WALL / ROOF (arcpro_geo.compiler.types)
    layer: str | None  # the layer name carried by the semantic object
    exterior: np.ndarray  # (n, 3) float64, CRS units
    holes: tuple[np.ndarray, ...]


@dataclass(frozen=True, eq=False)
class CityJSONBuilding:
    id: str
    attributes: dict
    program: Program | None
    surfaces: tuple[CityJSONSurface, ...]  # of the Building and of its BuildingParts, in part order
    geometry_type: str | None  # "Solid", "MultiSolid" (older files) or None; the parts' for a Building with parts
    parts: tuple[str, ...] = ()  # ids of the BuildingPart children


@dataclass(frozen=True, eq=False)
class CityJSONFile:
    path: Path
    crs: str | None
    metadata: dict
    buildings: tuple[CityJSONBuilding, ...]
    is_seq: bool

    def by_id(self) -> dict[str, CityJSONBuilding]:
        return {b.id: b for b in self.buildings}


def is_seq_path(path) -> bool:
    name = str(path).lower()
    return name.endswith(".jsonl") or name.endswith(".city.jsonl")


def program_from_attributes(attrs: dict, where: str = "") -> Program | None:
    """The building's program from its attributes (JSON form preferred: exact floats)."""
    pj = attrs.get("program_json")
    if isinstance(pj, str):
        pj = json.loads(pj)
    if isinstance(pj, dict):
        return program_from_json(pj)
    text = attrs.get("program")
    if isinstance(text, str) and text.strip():
        return parse_program(text)
    return None


def load_documents(path) -> tuple[dict, list[dict]]:
    """``(header, features)``: for a CityJSON file the document itself and one pseudo-feature per
    top-level city object (with its children, e.g. a Building's parts) sharing its vertices; for
    CityJSONSeq the first line and the feature lines."""
    path = Path(path)
    if is_seq_path(path):
        with open(path, encoding="utf-8") as f:
            lines = [ln for ln in f if ln.strip()]
        if not lines:
            raise ValueError(f"{path}: empty CityJSONSeq file")
        header = json.loads(lines[0])
        if header.get("type") != "CityJSON":
            raise ValueError(f"{path}:1: the first line of a CityJSONSeq must be a CityJSON object")
        feats = []
        for n, ln in enumerate(lines[1:], start=2):
            feat = json.loads(ln)
            if feat.get("type") != "CityJSONFeature":
                raise ValueError(f"{path}:{n}: expected a CityJSONFeature, found {feat.get('type')!r}")
            feats.append(feat)
        return header, feats
    with open(path, encoding="utf-8") as f:
        doc = json.load(f)
    if doc.get("type") != "CityJSON":
        raise ValueError(f"{path}: not a CityJSON document (type {doc.get('type')!r})")
    objs = doc.get("CityObjects", {})
    feats = [{"type": "CityJSONFeature", "id": k, "vertices": doc["vertices"],
              "CityObjects": {k: v, **{c: objs[c] for c in v.get("children", []) if c in objs}}}
             for k, v in objs.items() if not v.get("parents")]
    return doc, feats


def _surfaces(geom: dict, world: np.ndarray) -> list[CityJSONSurface]:
    sem = geom.get("semantics", {})
    sem_surf = sem.get("surfaces", [])
    if geom["type"] == "Solid":
        solids, values = [geom["boundaries"]], [sem.get("values", [])]
    elif geom["type"] == "MultiSolid" or geom["type"] == "CompositeSolid":
        solids, values = geom["boundaries"], sem.get("values", [])
    else:
        raise ValueError(f"unsupported geometry type {geom['type']!r}")
    out = []
    for solid, sv in zip(solids, values or [None] * len(solids)):
        for si, shell in enumerate(solid):
            for fi, face in enumerate(shell):
                idx = sv[si][fi] if sv else None
                s = sem_surf[idx] if idx is not None else {}
                out.append(CityJSONSurface(
                    kind=SEMANTIC_KIND.get(s.get("type"), -1), layer=s.get("layer"),
                    exterior=world[face[0]], holes=tuple(world[r] for r in face[1:]),
                ))
    return out


def read_cityjson(path) -> CityJSONFile:
    """Read a ``.city.json`` or ``.city.jsonl`` file written by ``arcpro_geo.export``."""
    header, feats = load_documents(path)
    tr = header.get("transform", {"scale": [1, 1, 1], "translate": [0, 0, 0]})
    scale, translate = np.asarray(tr["scale"], float), np.asarray(tr["translate"], float)
    buildings = []
    for feat in feats:
        verts = np.asarray(feat.get("vertices", []), dtype=np.float64).reshape(-1, 3)
        world = verts * scale + translate
        for oid, obj in feat["CityObjects"].items():
            if obj.get("type") != "Building":
                continue
            attrs = dict(obj.get("attributes", {}))
            parts = [c for c in obj.get("children", []) if feat["CityObjects"].get(c, {}).get("type") == "BuildingPart"]
            geoms = [g for o in [obj, *(feat["CityObjects"][c] for c in parts)] for g in o.get("geometry", [])[:1]]
            surfaces = [s for g in geoms for s in _surfaces(g, world)]
            buildings.append(CityJSONBuilding(
                id=oid, attributes=attrs, program=program_from_attributes(attrs, oid),
                surfaces=tuple(surfaces), geometry_type=geoms[0]["type"] if geoms else None, parts=tuple(parts),
            ))
    md = header.get("metadata", {})
    return CityJSONFile(Path(path), crs_from_url(md.get("referenceSystem")), md, tuple(buildings),
                        is_seq_path(path))


def _remap_boundaries(b, remap: dict[int, int]):
    if isinstance(b, list):
        return [_remap_boundaries(x, remap) for x in b]
    return remap.setdefault(b, len(remap))


def subset_cityjson(doc: dict, keep: set[str]) -> dict:
    """A copy of CityJSON ``doc`` with only the city objects in ``keep`` (and their children, the
    parts of a kept building) and only the vertices they use (re-indexed); the metadata's extent is
    left as the city's."""
    remap: dict[int, int] = {}
    objects = {}
    keep = set(keep)
    todo = list(keep)
    while todo:  # a kept building keeps its parts
        for c in doc["CityObjects"].get(todo.pop(), {}).get("children", []):
            if c not in keep:
                keep.add(c)
                todo.append(c)
    for oid, obj in doc["CityObjects"].items():
        if oid not in keep:
            continue
        obj = dict(obj)
        obj["geometry"] = [dict(g, boundaries=_remap_boundaries(g["boundaries"], remap)) for g in obj.get("geometry", [])]
        objects[oid] = obj
    old = doc["vertices"]
    vertices = [None] * len(remap)
    for o, n in remap.items():
        vertices[n] = old[o]
    return dict(doc, CityObjects=objects, vertices=vertices)
