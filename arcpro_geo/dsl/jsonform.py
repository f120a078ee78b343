"""The JSON form of programs (the interchange format) and file loading by extension.

``{"ground_z": 0.0, "layers": [{"name": "L1", "parent": null, "h": 10.0,
"contour": [[0, 0], [20, 0], [20, 10], [0, 10]], "roof": {"type": "gable", "rise": 3.0, "edge": 0}},
...]}`` in world units; ``parent: null`` stands on the ground; a flat layer has no ``roof`` (or
``{"type": "flat"}``, read as flat); hip and pyramid roofs have no ``edge``. Keys other than these
are errors, so a misspelt key never passes silently.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from .checks import check_program
from .errors import ProgramSyntaxError
from .grammar import EDGE_ROOFS, GROUND_ASCII, GROUND_NAME, MAX_TEXT_BYTES
from .program import Layer, Program, Roof
from .text import format_program, parse_program


PROGRAM_KEYS = ("ground_z", "layers")
LAYER_KEYS = ("name", "parent", "h", "contour", "roof")
ROOF_KEYS = ("type", "rise", "edge")


def roof_to_json(roof: Roof | None) -> dict | None:
    """JSON of a roof; None for a flat layer (the key is then left out)."""
    if roof is None or (roof.type == "flat" and roof.rise == 0 and roof.edge == 0):
        return None
    d = {"type": roof.type, "rise": float(roof.rise)}
    if roof.type in EDGE_ROOFS or roof.edge != 0:
        d["edge"] = int(roof.edge)
    return d


def program_to_json(program: Program) -> dict:
    layers = []
    for l in program.layers:
        d = {"name": l.name, "parent": l.parent, "h": float(l.h),
             "contour": [[float(x), float(y)] for x, y in l.contour]}
        roof = roof_to_json(l.roof)
        if roof is not None:
            d["roof"] = roof
        layers.append(d)
    return {"ground_z": float(program.ground_z), "layers": layers}


def _no_unknown_keys(d: dict, known: tuple[str, ...], where: str, what: str) -> None:
    unknown = [k for k in d if k not in known]
    if unknown:
        raise ProgramSyntaxError(f"unknown key {unknown[0]!r} in {what}; known keys: {', '.join(known)}", where)


def roof_from_json(d, where: str, layer: str) -> Roof | None:
    """A roof from its JSON object; ``{"type": "flat"}`` is None (flat)."""
    if not isinstance(d, dict):
        raise ProgramSyntaxError(f"roof of {layer} must be an object like "
                                 '{"type": "gable", "rise": 3.0, "edge": 0}', where)
    _no_unknown_keys(d, ROOF_KEYS, where, f"the roof of {layer}")
    t = d.get("type")
    if not isinstance(t, str):
        raise ProgramSyntaxError(f"roof of {layer}: 'type' must be a roof type name, got {json.dumps(t)[:40]}", f"{where}.type")
    if t == "flat" and set(d) == {"type"}:
        return None
    if t != "flat" and "rise" not in d:
        raise ProgramSyntaxError(f"roof of {layer} ({t}): missing key 'rise'", where)
    if t in EDGE_ROOFS and "edge" not in d:
        raise ProgramSyntaxError(f"roof of {layer} ({t}): missing key 'edge' (the contour edge that orients it)", where)
    rise = _number(d.get("rise", 0.0), f"{where}.rise")
    edge = d.get("edge", 0)
    if isinstance(edge, bool) or not isinstance(edge, int):
        raise ProgramSyntaxError(f"roof of {layer} ({t}): edge must be an integer vertex index, "
                                 f"got {json.dumps(edge)[:40]}", f"{where}.edge")
    return Roof(t, rise, edge)


def _number(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProgramSyntaxError(f"expected a number, got {json.dumps(v)[:40]}", where)
    return float(v)


def program_from_json(doc, check: bool = True) -> Program:
    """Build a program from its JSON form; errors name the JSON path (``layers[2].h``)."""
    if not isinstance(doc, dict):
        raise ProgramSyntaxError("a program document must be a JSON object", "$")
    if "ground_z" not in doc:
        raise ProgramSyntaxError("missing key 'ground_z'", "$")
    _no_unknown_keys(doc, PROGRAM_KEYS, "$", "a program")
    if not isinstance(doc.get("layers"), list):
        raise ProgramSyntaxError("'layers' must be a list", "$.layers")
    ground = _number(doc["ground_z"], "ground_z")
    layers = []
    for i, item in enumerate(doc["layers"]):
        w = f"layers[{i}]"
        if not isinstance(item, dict):
            raise ProgramSyntaxError("a layer must be an object", w)
        _no_unknown_keys(item, LAYER_KEYS, w, f"layer {item.get('name', i)}")
        for key in ("name", "h", "contour"):
            if key not in item:
                raise ProgramSyntaxError(f"missing key {key!r}", w)
        name = item["name"]
        if not isinstance(name, str):
            raise ProgramSyntaxError("name must be a string", f"{w}.name")
        parent = item.get("parent")
        if parent in (GROUND_NAME, GROUND_ASCII):
            parent = None
        if parent is not None and not isinstance(parent, str):
            raise ProgramSyntaxError("parent must be a layer name or null", f"{w}.parent")
        contour = item["contour"]
        if not isinstance(contour, list):
            raise ProgramSyntaxError("contour must be a list of [x, y] pairs", f"{w}.contour")
        pts = []
        for k, p in enumerate(contour):
            if not isinstance(p, list) or len(p) != 2:
                raise ProgramSyntaxError("a vertex must be [x, y]", f"{w}.contour[{k}]")
            pts.append((_number(p[0], f"{w}.contour[{k}][0]"), _number(p[1], f"{w}.contour[{k}][1]")))
        roof = roof_from_json(item["roof"], f"{w}.roof", name) if "roof" in item else None
        layers.append(Layer(name, parent, _number(item["h"], f"{w}.h"), tuple(pts), roof))
    program = Program(ground, tuple(layers))
    if check:
        check_program(program)
    return program


def dumps_json(program: Program) -> str:
    return json.dumps(program_to_json(program), indent=None, separators=(", ", ": ")) + "\n"


def loads_json(text: str, check: bool = True) -> Program:
    try:
        doc = json.loads(text, parse_constant=lambda c: math.nan if c == "NaN" else float(c))
    except json.JSONDecodeError as e:
        raise ProgramSyntaxError(f"invalid JSON: {e.msg}", f"line {e.lineno}, col {e.colno}") from None
    return program_from_json(doc, check=check)


def load_program(path, check: bool = True) -> Program:
    """Read a program file: ``.json`` is the JSON form, anything else (``.txt``) the text form."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"program file not found: {path}")
    if path.stat().st_size > MAX_TEXT_BYTES:
        raise ProgramSyntaxError(f"{path}: larger than {MAX_TEXT_BYTES} bytes")
    text = path.read_text(encoding="utf-8")
    try:
        if path.suffix.lower() == ".json":
            return loads_json(text, check=check)
        return parse_program(text, check=check)
    except ProgramSyntaxError as e:
        raise type(e)(e.message, f"{path}: {e.where}" if e.where else str(path)) from None
    except ValueError as e:  # ProgramCheckError is a ValueError subclass with .where
        if hasattr(e, "message"):
            raise type(e)(e.message, f"{path}: {e.where}" if e.where else str(path)) from None
        raise


def save_program(program: Program, path) -> None:
    """Write ``.json`` as the JSON form, anything else as canonical text (atomically)."""
    path = Path(path)
    text = dumps_json(program) if path.suffix.lower() == ".json" else format_program(program)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
