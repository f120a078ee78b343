"""The canonical text form of programs: one statement per line.

::

    Φ = SetGround(z=0.0)
    L1 = CreateLayer(parent=Φ, h=10.0, c=[(0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0)])
    L2 = CreateLayer(parent=L1, h=4.5, c=[(2.0, 2.0), (18.0, 2.0), (18.0, 8.0), (2.0, 8.0)], roof=Gable(rise=3.0, edge=0))

A pitched roof is a fourth argument ``roof=Shed(rise=r, edge=k)``, ``Gable(rise=r, edge=k)``,
``Hip(rise=r)`` or ``Pyramid(rise=r)``; a flat layer has none (``roof=Flat()`` reads as flat).
Numbers are written as Python's shortest round-trip ``repr``, so ``parse(format(p)) == p`` exactly
and ``format(parse(t)) == t`` for canonical text. The parser also accepts ``G`` for ``Φ``,
positional arguments, keyword arguments in any order, integers, blank lines and ``#`` comments.
"""
from __future__ import annotations

import re

from .checks import check_program
from .errors import ProgramSyntaxError, at
from .grammar import CREATE_LAYER, EDGE_ROOFS, GROUND_ASCII, GROUND_NAME, MAX_TEXT_BYTES, ROOF_CALLS, SET_GROUND
from .program import Layer, Program, Roof

_ROOF_OF_CALL = {c: t for t, c in ROOF_CALLS.items()}

_TOKEN = re.compile(
    r"""
    (?P<ws>[ \t]+)
  | (?P<comment>\#[^\n]*)
  | (?P<num>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)\b)
  | (?P<name>[A-Za-z_Φ][A-Za-z0-9_]*)
  | (?P<punct>[=(),\[\]])
    """,
    re.VERBOSE,
)


def fmt_num(v: float) -> str:
    return repr(float(v))


def format_roof(roof: Roof | None) -> str:
    """Text of a roof argument value (``Gable(rise=3.0, edge=0)``); empty for a flat layer."""
    if roof is None or (roof.type == "flat" and roof.rise == 0 and roof.edge == 0):
        return ""
    call = ROOF_CALLS.get(roof.type, roof.type)
    if roof.type == "flat":
        return f"{call}(rise={fmt_num(roof.rise)}, edge={roof.edge})"
    if roof.type in EDGE_ROOFS or roof.edge != 0:
        return f"{call}(rise={fmt_num(roof.rise)}, edge={roof.edge})"
    return f"{call}(rise={fmt_num(roof.rise)})"


def format_program(program: Program) -> str:
    """Canonical text of ``program`` (statement order kept as is)."""
    lines = [f"{GROUND_NAME} = {SET_GROUND}(z={fmt_num(program.ground_z)})"]
    for layer in program.layers:
        parent = GROUND_NAME if layer.parent is None else layer.parent
        pts = ", ".join(f"({fmt_num(x)}, {fmt_num(y)})" for x, y in layer.contour)
        roof = format_roof(layer.roof)
        lines.append(
            f"{layer.name} = {CREATE_LAYER}(parent={parent}, h={fmt_num(layer.h)}, c=[{pts}]"
            + (f", roof={roof})" if roof else ")")
        )
    return "\n".join(lines) + "\n"


class _Lexer:
    def __init__(self, line_text: str, line_no: int):
        self.items: list[tuple[str, str, int]] = []  # (kind, text, col)
        self.line_no = line_no
        pos = 0
        while pos < len(line_text):
            m = _TOKEN.match(line_text, pos)
            if not m:
                raise ProgramSyntaxError(
                    f"unexpected character {line_text[pos]!r}", at(line_no, pos + 1)
                )
            kind = m.lastgroup
            if kind not in ("ws", "comment"):
                self.items.append((kind, m.group(), pos + 1))
            pos = m.end()
        self.i = 0
        self.end_col = len(line_text) + 1

    def peek(self) -> tuple[str, str, int] | None:
        return self.items[self.i] if self.i < len(self.items) else None

    def where(self) -> str:
        tok = self.peek()
        return at(self.line_no, tok[2] if tok else self.end_col)

    def take(self, kind: str | None = None, text: str | None = None, what: str = "") -> tuple[str, str, int]:
        tok = self.peek()
        if tok is None or (kind and tok[0] != kind) or (text is not None and tok[1] != text):
            found = "end of line" if tok is None else repr(tok[1])
            raise ProgramSyntaxError(f"expected {what or text or kind}, found {found}", self.where())
        self.i += 1
        return tok

    def accept(self, text: str) -> bool:
        tok = self.peek()
        if tok is not None and tok[1] == text:
            self.i += 1
            return True
        return False

    def number(self, what: str) -> float:
        tok = self.take("num", what=what)
        return float(tok[1])

    def done(self) -> None:
        if self.peek() is not None:
            raise ProgramSyntaxError(f"unexpected {self.peek()[1]!r} after the statement", self.where())


def _is_ground(name: str) -> bool:
    return name in (GROUND_NAME, GROUND_ASCII)


def _parse_contour(lx: _Lexer) -> tuple[tuple[float, float], ...]:
    lx.take(text="[", what="'[' starting the contour")
    pts = []
    while True:
        lx.take(text="(", what="'(' starting a vertex")
        x = lx.number("x coordinate")
        lx.take(text=",", what="',' between x and y")
        y = lx.number("y coordinate")
        lx.take(text=")", what="')' closing the vertex")
        pts.append((x, y))
        if not lx.accept(","):
            break
        if lx.peek() is not None and lx.peek()[1] == "]":
            break
    lx.take(text="]", what="']' closing the contour")
    return tuple(pts)


def _parse_roof(lx: _Lexer) -> Roof | None:
    """``Gable(rise=3.0, edge=0)`` (keywords in any order, or positional rise, edge); ``Flat()``
    is None."""
    tok = lx.peek()
    if tok is None or tok[0] != "name" or tok[1] not in _ROOF_OF_CALL:
        found = "end of line" if tok is None else repr(tok[1])
        raise ProgramSyntaxError(f"expected a roof ({', '.join(ROOF_CALLS.values())}), found {found}", lx.where())
    lx.take()
    kind = _ROOF_OF_CALL[tok[1]]
    lx.take(text="(", what=f"'(' after {tok[1]}")
    vals: dict[str, float | int] = {}
    order = ["rise", "edge"]
    k = 0
    while lx.peek() is not None and lx.peek()[1] != ")":
        if k:
            lx.take(text=",", what="',' between roof arguments")
            if lx.peek() is not None and lx.peek()[1] == ")":
                break
        if k >= 2:
            raise ProgramSyntaxError(f"{tok[1]} takes at most rise and edge", lx.where())
        key = order[k]
        nxt = lx.peek()
        if nxt is not None and nxt[0] == "name":
            if nxt[1] not in order:
                raise ProgramSyntaxError(f"unknown roof argument {nxt[1]!r}; expected rise or edge", lx.where())
            key = nxt[1]
            lx.take(); lx.take(text="=", what=f"'=' after {key}")
        if key in vals:
            raise ProgramSyntaxError(f"roof argument {key} given twice", lx.where())
        if key == "rise":
            vals[key] = lx.number("the roof rise")
        else:
            num = lx.take("num", what="the roof edge (a vertex index)")
            if not num[1].lstrip("+").isdigit():
                raise ProgramSyntaxError(f"roof edge must be a non-negative integer, found {num[1]!r}",
                                         at(lx.line_no, num[2]))
            vals[key] = int(num[1])
        k += 1
    lx.take(text=")", what=f"')' closing {tok[1]}")
    if kind == "flat" and not vals:
        return None
    if kind != "flat" and "rise" not in vals:
        raise ProgramSyntaxError(f"{tok[1]} needs a rise", at(lx.line_no, tok[2]))
    if kind in EDGE_ROOFS and "edge" not in vals:
        raise ProgramSyntaxError(f"{tok[1]} needs an edge (the contour edge that orients it)", at(lx.line_no, tok[2]))
    return Roof(kind, float(vals.get("rise", 0.0)), int(vals.get("edge", 0)))


def parse_program(text: str, check: bool = True) -> Program:
    """Parse the text form. Errors name line and column; ``check`` also validates the program."""
    if len(text.encode("utf-8", "surrogatepass")) > MAX_TEXT_BYTES:
        raise ProgramSyntaxError(f"program text larger than {MAX_TEXT_BYTES} bytes")
    ground_z = None
    layers: list[Layer] = []
    where: dict[str, dict[str, str]] = {}
    for line_no, raw in enumerate(text.splitlines(), start=1):
        lx = _Lexer(raw, line_no)
        if lx.peek() is None:
            continue
        _, target, tcol = lx.take("name", what="a statement target (Φ or a layer name)")
        lx.take(text="=", what="'='")
        _, fn, fcol = lx.take("name", what=f"{SET_GROUND} or {CREATE_LAYER}")
        lx.take(text="(", what="'('")
        if fn == SET_GROUND:
            if not _is_ground(target):
                raise ProgramSyntaxError(f"{SET_GROUND} must be assigned to {GROUND_NAME}", at(line_no, tcol))
            if ground_z is not None:
                raise ProgramSyntaxError(f"{SET_GROUND} appears twice", at(line_no, fcol))
            if layers:
                raise ProgramSyntaxError(f"{SET_GROUND} must come before every layer", at(line_no, fcol))
            if lx.peek() and lx.peek()[1] == "z":
                lx.take(); lx.take(text="=", what="'=' after z")
            where[GROUND_NAME] = {"z": lx.where()}
            ground_z = lx.number("the ground height z")
            lx.take(text=")", what="')'")
            lx.done()
            continue
        if fn != CREATE_LAYER:
            raise ProgramSyntaxError(f"unknown statement {fn!r}; expected {SET_GROUND} or {CREATE_LAYER}", at(line_no, fcol))
        if ground_z is None:
            raise ProgramSyntaxError(f"{SET_GROUND} must come first", at(line_no, tcol))
        if _is_ground(target):
            raise ProgramSyntaxError(f"a layer cannot be named {target}", at(line_no, tcol))
        args: dict[str, object] = {}
        cols: dict[str, str] = {"name": at(line_no, tcol)}
        order = ["parent", "h", "c", "roof"]
        for k in range(4):
            if k:
                if k == 3 and (lx.peek() is None or lx.peek()[1] != ","):
                    break
                lx.take(text=",", what="',' between arguments")
                if k == 3 and lx.peek() is not None and lx.peek()[1] == ")":
                    break
            tok = lx.peek()
            key = order[k]
            if tok and tok[0] == "name" and tok[1] in order and lx.i + 1 < len(lx.items) and lx.items[lx.i + 1][1] == "=":
                key = tok[1]
                lx.take(); lx.take(text="=")
            if key in args:
                raise ProgramSyntaxError(f"argument {key} given twice", lx.where())
            cols[key] = lx.where()
            if key == "parent":
                args[key] = lx.take("name", what="a parent (Φ or a layer name)")[1]
            elif key == "h":
                args[key] = lx.number("the layer height h")
            elif key == "c":
                args[key] = _parse_contour(lx)
            else:
                args[key] = _parse_roof(lx)
        lx.accept(",")
        lx.take(text=")", what="')' closing CreateLayer")
        lx.done()
        missing = [key for key in order[:3] if key not in args]
        if missing:
            raise ProgramSyntaxError(f"{CREATE_LAYER} of {target} lacks {', '.join(missing)}", at(line_no, fcol))
        parent = args["parent"]
        layers.append(Layer(target, None if _is_ground(parent) else parent, args["h"], args["c"], args.get("roof")))
        where[target] = cols
    if ground_z is None:
        raise ProgramSyntaxError(f"no {SET_GROUND} statement", at(1, 1))
    program = Program(ground_z, tuple(layers))
    if check:
        check_program(program, where=where)
    return program

