"""The filter expression language: tokenizer and recursive-descent parser (docs/filter.md).

User text is never handed to Python's ``eval``/``exec``/``ast``: it is tokenised and parsed here
into a small tree of frozen nodes, every name is resolved while parsing (so a typo is reported
before any building is looked at, with its column and the list of known names), and the tree is
evaluated by ``arcpro_geo.export.filter``. Length and nesting are bounded so a hostile expression
cannot exhaust the stack.

Grammar (lowest precedence first)::

    expr     := or
    or       := and ("or" and)*
    and      := not ("and" not)*
    not      := "not" not | compare
    compare  := sum (("==" | "!=" | "<" | "<=" | ">" | ">=") sum | "in" list)?
    sum      := product (("+" | "-") product)*
    product  := unary (("*" | "/" | "%") unary)*
    unary    := "-" unary | postfix
    postfix  := primary ("." FIELD)*
    primary  := NUMBER | STRING | "true" | "false" | "null" | list | "(" expr ")"
              | QUANT "(" NAME "in" source [":" expr] ")"
              | FUNC "(" [expr ("," expr)*] ")"
              | NAME
    list     := "[" [expr ("," expr)*] "]"
    source   := "layers" | "roots" | "children" "(" expr ")"
"""
from __future__ import annotations

import re
from dataclasses import dataclass

MAX_EXPRESSION_CHARS = 4000
MAX_NESTING = 64

#: Building attributes by name -> meaning (units); the filter's vocabulary (docs/filter.md).
ATTRIBUTES = {
    "layers": "number of layers (CreateLayer statements)",
    "roots": "number of root layers (standing on the ground)",
    "depth": "tree depth: 1 = only roots, 0 = no program",
    "max_height": "top of the highest layer above the ground, m",
    "ground_z": "ground height (SetGround z), CRS units",
    "footprint_area": "area of the root layers' contours, m²",
    "total_area": "sum of all layers' contour areas, m²",
    "vertices": "total number of contour vertices",
    "min_layer_height": "smallest layer height h, m",
    "max_layer_height": "largest layer height h, m",
    "max_children": "largest number of children of one layer",
    "roof": "the building's roof type (text: flat, shed, gable, hip, pyramid): that of the layer whose roof "
            "covers the largest part of the roof seen from above",
    "pitch": "pitch of that layer's roof, degrees (0 for flat)",
    "roof_type": "CityGML roof type code: 1000 flat, 1010 shed, 1030 gable, 1040 hip, 1070 pyramid, "
                 "1130 a combination",
    "h_roof_min": "lowest point of the roof surface above the ground, m",
    "h_roof_max": "highest point of the roof surface above the ground, m",
    "h_roof_50p": "median height of the roof surface above the ground (area-weighted), m",
    "h_roof_70p": "70th percentile of the roof surface's height above the ground, m",
    "roof_n_planes": "number of roof planes seen from above",
    "slope": "slope of the dominant (largest visible) roof plane, degrees",
    "azimuth": "direction the dominant roof plane faces, degrees clockwise from north (null when flat)",
    "verdict": "ok / degraded / skipped / failed",
    "reason": "why a building is degraded, skipped or failed (text), null when ok",
    "source": "where the building's program came from: model, roof_fit (the fitted candidate), lod1, osm_tags (a building the cloud does not show, from its OpenStreetMap tags) or neighbours (one it does not show, at the height of the buildings beside it) (text)",
    "fit_rmse": "RMSE of the input points to the model's surface, m",
    "fit_p90": "90th percentile of the point-to-surface distances, m",
    "id": "building id (text)",
    "model_id": "id of the model that predicted the program (text)",
    "tile": "tile the building was processed in (text)",
    "root": "the first root layer (same as layer(1)); a layer value",
}

#: Fields of a layer value ``l.<field>``.
LAYER_FIELDS = {
    "h": "layer height, m",
    "area": "contour area, m²",
    "perimeter": "contour perimeter, m",
    "depth": "1 for a root, 2 for its children, ...",
    "children": "number of children",
    "top": "height of the layer's top above the ground, m",
    "base": "height of the layer's bottom above the ground, m",
    "vertices": "number of contour vertices",
    "index": "breadth-first index, 1-based (layer(index) is this layer)",
    "name": "layer name in the program (text)",
    "parent": "the parent layer (null for a root)",
    "roof": "roof type (text: flat, shed, gable, hip, pyramid)",
    "pitch": "roof pitch, degrees (0 for flat)",
    "rise": "height of the ridge or apex above the eaves, m (0 for flat)",
}

QUANTIFIERS = ("any", "all", "count", "sum", "min", "max")
FUNCTIONS = {"layer": (1, 1), "children": (1, 1), "abs": (1, 1), "min": (1, 16), "max": (1, 16)}
KEYWORDS = ("and", "or", "not", "in", "true", "false", "null")
SOURCES = ("layers", "roots")


class FilterError(ValueError):
    """A bad filter expression; ``column`` is 1-based (None when it concerns the whole text)."""

    def __init__(self, message: str, column: int | None = None, text: str | None = None):
        self.message, self.column, self.text = message, column, text
        where = f"column {column}: " if column else ""
        full = f"filter expression, {where}{message}"
        if text is not None and column:
            full += f"\n  {text}\n  {' ' * (column - 1)}^"
        super().__init__(full)


# --- nodes ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Const:
    value: object
    col: int


@dataclass(frozen=True)
class Attr:
    name: str
    col: int


@dataclass(frozen=True)
class Var:
    name: str
    col: int


@dataclass(frozen=True)
class Field:
    obj: object
    name: str
    col: int


@dataclass(frozen=True)
class Unary:
    op: str
    operand: object
    col: int


@dataclass(frozen=True)
class Binary:
    op: str
    left: object
    right: object
    col: int


@dataclass(frozen=True)
class ListLit:
    items: tuple
    col: int


@dataclass(frozen=True)
class Call:
    name: str
    args: tuple
    col: int


@dataclass(frozen=True)
class Source:
    kind: str  # "layers" | "roots" | "children"
    arg: object | None
    col: int


@dataclass(frozen=True)
class Quant:
    kind: str
    var: str
    source: Source
    body: object | None
    col: int


# --- tokens -----------------------------------------------------------------------------------
_TOKEN = re.compile(
    r"""
    (?P<ws>\s+)
  | (?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)
  | (?P<str>"(?:[^"\\]|\\.)*"|'(?:[^'\\]|\\.)*')
  | (?P<name>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<op>==|!=|<=|>=|[<>+\-*/%().,:\[\]])
    """,
    re.VERBOSE,
)


@dataclass(frozen=True)
class Token:
    kind: str  # num | str | name | kw | op | end
    text: str
    col: int


def tokenize(text: str) -> list[Token]:
    if len(text) > MAX_EXPRESSION_CHARS:
        raise FilterError(f"expression longer than {MAX_EXPRESSION_CHARS} characters")
    out, pos = [], 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m:
            hint = " (use == for equality)" if text[pos] == "=" else ""
            raise FilterError(f"unexpected character {text[pos]!r}{hint}", pos + 1, text)
        kind = m.lastgroup
        if kind != "ws":
            tok = m.group()
            if kind == "name" and tok in KEYWORDS:
                kind = "kw"
            out.append(Token(kind, tok, pos + 1))
        pos = m.end()
    out.append(Token("end", "", len(text) + 1))
    return out


def _unquote(s: str) -> str:
    body = s[1:-1]
    return re.sub(r"\\(.)", lambda m: {"n": "\n", "t": "\t"}.get(m.group(1), m.group(1)), body)


def _known_names() -> str:
    return ", ".join(sorted(ATTRIBUTES))


# --- parser -----------------------------------------------------------------------------------
class _Parser:
    def __init__(self, text: str):
        self.text = text
        self.toks = tokenize(text)
        self.i = 0
        self.scope: list[str] = []
        self.nesting = 0

    def error(self, msg: str, col: int | None = None):
        return FilterError(msg, col if col is not None else self.peek().col, self.text)

    def peek(self, k: int = 0) -> Token:
        return self.toks[min(self.i + k, len(self.toks) - 1)]

    def at(self, text: str) -> bool:
        t = self.peek()
        return t.kind in ("op", "kw") and t.text == text

    def expect(self, text: str, what: str | None = None) -> Token:
        t = self.peek()
        if not self.at(text):
            found = "the end of the expression" if t.kind == "end" else repr(t.text)
            raise self.error(f"expected {what or repr(text)}, found {found}")
        self.i += 1
        return t

    def parse(self):
        if self.peek().kind == "end":
            raise self.error("empty expression", 1)
        node = self.expr()
        t = self.peek()
        if t.kind != "end":
            raise self.error(f"unexpected {t.text!r} after a complete expression (missing 'and'/'or'?)")
        return node

    def expr(self):
        self.nesting += 1
        if self.nesting > MAX_NESTING:
            raise self.error(f"expression nested deeper than {MAX_NESTING} levels")
        try:
            return self.or_()
        finally:
            self.nesting -= 1

    def or_(self):
        node = self.and_()
        while self.at("or"):
            col = self.expect("or").col
            node = Binary("or", node, self.and_(), col)
        return node

    def and_(self):
        node = self.not_()
        while self.at("and"):
            col = self.expect("and").col
            node = Binary("and", node, self.not_(), col)
        return node

    def not_(self):
        if self.at("not"):
            col = self.expect("not").col
            self.nesting += 1
            if self.nesting > MAX_NESTING:
                raise self.error(f"expression nested deeper than {MAX_NESTING} levels")
            try:
                return Unary("not", self.not_(), col)
            finally:
                self.nesting -= 1
        return self.compare()

    def compare(self):
        node = self.sum_()
        t = self.peek()
        if t.kind == "op" and t.text in ("==", "!=", "<", "<=", ">", ">="):
            self.i += 1
            node = Binary(t.text, node, self.sum_(), t.col)
        elif self.at("in"):
            self.i += 1
            if not self.at("["):
                raise self.error("expected a list [a, b, ...] after 'in'")
            node = Binary("in", node, self.primary(), t.col)
        t = self.peek()
        if t.kind == "op" and t.text in ("==", "!=", "<", "<=", ">", ">="):
            raise self.error("comparisons cannot be chained: write 'a < b and b < c'")
        return node

    def sum_(self):
        node = self.product()
        while self.peek().kind == "op" and self.peek().text in "+-":
            t = self.peek()
            self.i += 1
            node = Binary(t.text, node, self.product(), t.col)
        return node

    def product(self):
        node = self.unary()
        while self.peek().kind == "op" and self.peek().text in ("*", "/", "%"):
            t = self.peek()
            self.i += 1
            node = Binary(t.text, node, self.unary(), t.col)
        return node

    def unary(self):
        if self.at("-"):
            col = self.expect("-").col
            self.nesting += 1
            if self.nesting > MAX_NESTING:
                raise self.error(f"expression nested deeper than {MAX_NESTING} levels")
            try:
                return Unary("-", self.unary(), col)
            finally:
                self.nesting -= 1
        return self.postfix()

    def postfix(self):
        node = self.primary()
        while self.at("."):
            self.i += 1
            t = self.peek()
            if t.kind != "name" or t.text not in LAYER_FIELDS:
                found = "nothing" if t.kind == "end" else repr(t.text)
                raise self.error(f"unknown layer field {found}; layer fields: {', '.join(LAYER_FIELDS)}")
            self.i += 1
            node = Field(node, t.text, t.col)
        return node

    def primary(self):
        t = self.peek()
        if t.kind == "num":
            self.i += 1
            return Const(float(t.text), t.col)
        if t.kind == "str":
            self.i += 1
            return Const(_unquote(t.text), t.col)
        if t.kind == "kw" and t.text in ("true", "false", "null"):
            self.i += 1
            return Const({"true": True, "false": False, "null": None}[t.text], t.col)
        if self.at("("):
            self.i += 1
            node = self.expr()
            self.expect(")", "')'")
            return node
        if self.at("["):
            self.i += 1
            items = []
            if not self.at("]"):
                items.append(self.expr())
                while self.at(","):
                    self.i += 1
                    items.append(self.expr())
            self.expect("]", "']' or ','")
            return ListLit(tuple(items), t.col)
        if t.kind == "name":
            return self.name()
        found = "the end of the expression" if t.kind == "end" else repr(t.text)
        raise self.error(f"expected a value, an attribute or '(', found {found}")

    def name(self):
        t = self.peek()
        self.i += 1
        if self.at("("):
            if t.text in QUANTIFIERS and self.peek(1).kind == "name" and self.peek(2).text == "in":
                return self.quantifier(t)
            return self.call(t)
        if t.text in self.scope:
            return Var(t.text, t.col)
        if t.text in ATTRIBUTES:
            return Attr(t.text, t.col)
        raise self.error(f"unknown name {t.text!r}; known attributes: {_known_names()}"
                         + (f"; bound here: {', '.join(self.scope)}" if self.scope else ""), t.col)

    def call(self, t: Token):
        if t.text not in FUNCTIONS:
            if t.text in QUANTIFIERS:
                raise self.error(f"{t.text}(...) needs the form {t.text}(x in layers: condition)", t.col)
            known = ", ".join(sorted(set(FUNCTIONS) | set(QUANTIFIERS)))
            raise self.error(f"unknown function {t.text!r}; functions: {known}", t.col)
        self.expect("(")
        args = []
        if not self.at(")"):
            args.append(self.expr())
            while self.at(","):
                self.i += 1
                args.append(self.expr())
        self.expect(")", "')' or ','")
        lo, hi = FUNCTIONS[t.text]
        if not lo <= len(args) <= hi:
            raise self.error(f"{t.text}() takes {lo if lo == hi else f'{lo} to {hi}'} argument(s), got {len(args)}", t.col)
        return Call(t.text, tuple(args), t.col)

    def quantifier(self, t: Token):
        self.expect("(")
        var = self.peek()
        if var.text in ATTRIBUTES or var.text in FUNCTIONS or var.text in QUANTIFIERS:
            raise self.error(f"{var.text!r} is a built-in name; choose another variable name", var.col)
        self.i += 1
        self.expect("in")
        source = self.source()
        self.scope.append(var.text)
        try:
            body = None
            if self.at(":"):
                self.i += 1
                body = self.expr()
            elif t.text != "count":
                raise self.error(f"expected ':' and a {'condition' if t.text in ('any', 'all') else 'value'}"
                                 f" in {t.text}({var.text} in ...: ...)")
        finally:
            self.scope.pop()
        self.expect(")", "')'")
        return Quant(t.text, var.text, source, body, t.col)

    def source(self) -> Source:
        t = self.peek()
        if t.kind == "name" and t.text in SOURCES:
            self.i += 1
            return Source(t.text, None, t.col)
        if t.kind == "name" and t.text == "children" and self.peek(1).text == "(":
            self.i += 2
            arg = self.expr()
            self.expect(")", "')'")
            return Source("children", arg, t.col)
        raise self.error("a quantifier ranges over 'layers', 'roots' or 'children(L)'")


def parse_expression(text: str):
    """Parse ``text`` into a node tree; raises ``FilterError`` with the column on any error."""
    if not isinstance(text, str):
        raise FilterError(f"an expression must be text, got {type(text).__name__}")
    return _Parser(text).parse()
