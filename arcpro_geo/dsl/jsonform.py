"""The JSON form of programs (the interchange format) and file loading by extension.

``{"ground_z": 0.0, "layers": [{"name": "L1", "parent": null, "h": 10.0,
"contour": [[0, 0], [20, 0], [20, 10], [0, 10]]}, ...]}`` in world units; ``parent: null`` stands
on the ground.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from .checks import check_program
from .errors import ProgramSyntaxError
from .grammar import GROUND_ASCII, GROUND_NAME, MAX_TEXT_BYTES
from .program import Layer, Program
from .text import format_program, parse_program


def program_to_json(program: Program) -> dict:
    return {
        "ground_z": float(program.ground_z),
        "layers": [
            {
                "name": l.name,
                "parent": l.parent,
                "h": float(l.h),
                "contour": [[float(x), float(y)] for x, y in l.contour],
            }
            for l in program.layers
        ],
    }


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
    if not isinstance(doc.get("layers"), list):
        raise ProgramSyntaxError("'layers' must be a list", "$.layers")
    ground = _number(doc["ground_z"], "ground_z")
    layers = []
    for i, item in enumerate(doc["layers"]):
        w = f"layers[{i}]"
        if not isinstance(item, dict):
            raise ProgramSyntaxError("a layer must be an object", w)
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
        layers.append(Layer(name, parent, _number(item["h"], f"{w}.h"), tuple(pts)))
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
