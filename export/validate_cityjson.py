"""A CityJSON 2.0 / CityJSONSeq validator for the checks that matter for our output, in-process.

The official validator (cjval, Rust) cannot be installed everywhere; the tests check our files with
the official CityJSON 2.0 schemas and with val3dity (tests/test_validators.py), and this module
runs anywhere without them. It covers cjval's error checks that apply to our files (structure,
vertex indices, semantics arrays) and its warnings (duplicate and unused vertices), plus geometric
checks: rings with >= 3 distinct vertices, closed 2-manifold shells (every edge used once in each
direction) and outward orientation (positive signed volume), and an extent that contains every
vertex.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BUILDING_SURFACES = {"GroundSurface", "WallSurface", "RoofSurface", "ClosureSurface", "OuterCeilingSurface",
                     "OuterFloorSurface", "Window", "Door", "InteriorWallSurface", "CeilingSurface", "FloorSurface"}
CRS_URL = re.compile(r"^https?://www\.opengis\.net/def/crs/[A-Za-z]+/[^/]+/\d+$")


@dataclass(frozen=True)
class ValidationReport:
    valid: bool
    errors: tuple[str, ...]


def _shell_errors(shell, verts: np.ndarray, where: str) -> list[str]:
    errs: list[str] = []
    edges: dict[tuple[int, int], int] = {}
    vol = 0.0
    for fi, face in enumerate(shell):
        if not isinstance(face, list) or not face:
            errs.append(f"{where} surface {fi}: a surface must be a non-empty array of rings")
            continue
        area = np.zeros(3)
        for ri, ring in enumerate(face):
            if not isinstance(ring, list) or any(not isinstance(i, int) for i in ring):
                errs.append(f"{where} surface {fi} ring {ri}: a ring must be an array of vertex indices")
                return errs
            if any(i < 0 or i >= len(verts) for i in ring):
                errs.append(f"{where} surface {fi} ring {ri}: vertex index out of range (have {len(verts)} vertices)")
                return errs
            if len(set(ring)) < 3:
                errs.append(f"{where} surface {fi} ring {ri}: fewer than 3 distinct vertices")
            for a, b in zip(ring, ring[1:] + ring[:1]):
                edges[(a, b)] = edges.get((a, b), 0) + 1
                area += np.cross(verts[a], verts[b]) / 2.0
        vol += float(verts[face[0][0]] @ area) / 3.0
    for (a, b), n in edges.items():
        if n != 1:
            errs.append(f"{where}: edge {a}-{b} used {n} times in the same direction (non-manifold or flipped ring)")
        elif edges.get((b, a)) != 1:
            errs.append(f"{where}: edge {a}-{b} has no opposite edge (open shell or flipped ring)")
    if not errs and vol <= 0:
        errs.append(f"{where}: signed volume {vol:.3f} <= 0 (faces point inwards)")
    return errs


def _geometry_errors(g: dict, verts: np.ndarray, where: str, used: set[int]) -> list[str]:
    errs: list[str] = []
    if "lod" not in g:
        errs.append(f"{where}: geometry without 'lod'")
    if g.get("type") == "Solid":
        solids, values = [g.get("boundaries")], [g.get("semantics", {}).get("values")]
    elif g.get("type") in ("MultiSolid", "CompositeSolid"):
        solids, values = g.get("boundaries"), g.get("semantics", {}).get("values")
    else:
        return [f"{where}: geometry type {g.get('type')!r} is not a solid"]
    if not isinstance(solids, list) or not all(isinstance(s, list) for s in solids):
        return [f"{where}: boundaries must be an array of solids (arrays of shells)"]
    surfaces = g.get("semantics", {}).get("surfaces", [])
    for s in surfaces:
        if s.get("type") not in BUILDING_SURFACES:
            errs.append(f"{where}: semantic surface type {s.get('type')!r} is not valid for a Building")
    if values is not None and (not isinstance(values, list) or len(values) != len(solids)):
        return errs + [f"{where}: semantics values do not have the shape of the boundaries"]
    for k, solid in enumerate(solids):
        for si, shell in enumerate(solid):
            errs += _shell_errors(shell, verts, f"{where} solid {k} shell {si}")
            used.update(i for face in shell for ring in face for i in ring if isinstance(i, int))
            if values is not None:
                sv = values[k][si] if si < len(values[k]) else None
                if not isinstance(sv, list) or len(sv) != len(shell):
                    errs.append(f"{where} solid {k} shell {si}: semantics values do not match the surfaces")
                elif any(v is not None and not (isinstance(v, int) and 0 <= v < len(surfaces)) for v in sv):
                    errs.append(f"{where} solid {k} shell {si}: semantics value out of range")
    return errs


def validate_cityjson(doc: dict, is_feature_of: dict | None = None) -> ValidationReport:
    """Validate a CityJSON document, or a CityJSONFeature when ``is_feature_of`` is its header."""
    header = is_feature_of or doc
    errs: list[str] = []
    want = "CityJSONFeature" if is_feature_of else "CityJSON"
    if doc.get("type") != want:
        errs.append(f"type must be {want!r}, got {doc.get('type')!r}")
    if header.get("version") != "2.0":
        errs.append(f"version must be '2.0', got {header.get('version')!r}")
    for key in ("CityObjects", "vertices"):
        if key not in doc:
            errs.append(f"missing required key {key!r}")
    tr = header.get("transform")
    if not (isinstance(tr, dict) and len(tr.get("scale", [])) == 3 and len(tr.get("translate", [])) == 3):
        errs.append("transform with 3 scale and 3 translate values is required")
    if errs:
        return ValidationReport(False, tuple(errs))
    raw = doc["vertices"]
    if not all(isinstance(v, list) and len(v) == 3 and all(isinstance(c, int) for c in v) for v in raw):
        return ValidationReport(False, ("vertices must be [x, y, z] integer triples",))
    if len({tuple(v) for v in raw}) != len(raw):
        errs.append("duplicate vertices")
    verts = np.asarray(raw, dtype=np.float64).reshape(-1, 3) * tr["scale"] + tr["translate"]
    used: set[int] = set()
    if is_feature_of and doc.get("id") not in doc["CityObjects"]:
        errs.append(f"feature id {doc.get('id')!r} is not one of its CityObjects")
    for oid, obj in doc["CityObjects"].items():
        if "type" not in obj:
            errs.append(f"CityObject {oid}: no type")
        for gi, g in enumerate(obj.get("geometry", [])):
            errs += _geometry_errors(g, verts, f"CityObject {oid} geometry {gi}", used)
    if used != set(range(len(raw))):
        errs.append(f"{len(raw) - len(used & set(range(len(raw))))} unused vertices")
    md = header.get("metadata", {})
    if "referenceSystem" in md and not CRS_URL.match(str(md["referenceSystem"])):
        errs.append(f"metadata.referenceSystem {md['referenceSystem']!r} is not an OGC CRS URL")
    ext = md.get("geographicalExtent")
    if ext is not None:
        if not (isinstance(ext, list) and len(ext) == 6):
            errs.append("metadata.geographicalExtent must be 6 numbers")
        elif len(verts) and (np.any(verts.min(0) < np.array(ext[:3]) - 1e-3) or np.any(verts.max(0) > np.array(ext[3:]) + 1e-3)):
            errs.append("metadata.geographicalExtent does not contain every vertex")
    return ValidationReport(not errs, tuple(errs))


def validate_file(path) -> ValidationReport:
    """Validate a ``.city.json`` or ``.city.jsonl`` file."""
    path = Path(path)
    try:
        if not str(path).endswith(".jsonl"):
            return validate_cityjson(json.loads(path.read_text(encoding="utf-8")))
        lines = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
        header = json.loads(lines[0]) if lines else {}
    except json.JSONDecodeError as e:
        return ValidationReport(False, (f"{path}: not valid JSON ({e})",))
    errs: list[str] = []
    if header.get("type") != "CityJSON" or header.get("CityObjects") != {} or header.get("vertices") != []:
        errs.append("line 1: must be a CityJSON object with empty CityObjects and vertices")
    for n, ln in enumerate(lines[1:], start=2):
        rep = validate_cityjson(json.loads(ln), is_feature_of=header)
        errs += [f"line {n}: {e}" for e in rep.errors]
    return ValidationReport(not errs, tuple(errs))
