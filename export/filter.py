"""Select buildings by program attributes: ``filter_records(records, "layers == 2 and
layer(2).h > layer(1).h")`` (the paper's "two-layer buildings whose second layer is higher than the
first") or with any Python callable.

Semantics, chosen so a query over a whole city never crashes halfway: a building without a
program has ``null`` program attributes; every comparison with a ``null`` value is false (as in SQL), except against
the literal ``null``: ``x == null`` / ``x != null`` ask whether a value is missing; arithmetic with ``null`` gives ``null``, ``and``/``or``/``not`` read ``null`` as
false. Type errors (a text compared with a number) are ``FilterError``s naming the column.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from arcpro_geo.dsl import Layer, Program, attributes

from .filter_lang import (
    ATTRIBUTES, LAYER_FIELDS, Attr, Binary, Call, Const, Field, FilterError, ListLit, Quant, Unary, Var,
    parse_expression,
)

__all__ = ["ATTRIBUTES", "LAYER_FIELDS", "FilterError", "Subject", "Expression", "compile_filter",
           "filter_records", "subject_of"]

RECORD_FIELDS = ("verdict", "reason", "source", "fit_rmse", "fit_p90", "id", "model_id", "tile")


@dataclass(frozen=True, eq=False)
class Subject:
    """What an expression is evaluated on: a program (or None) and the record-level values
    (``verdict``, ``fit_rmse``, ``id``, ...)."""

    program: Program | None
    values: dict = field(default_factory=dict)


class _Tree:
    """Per-program lookups computed once per building."""

    def __init__(self, program: Program):
        self.program = program
        self.order = program.bfs()
        self.index = {l.name: i + 1 for i, l in enumerate(self.order)}
        self.by_name = {l.name: l for l in program.layers}
        self.children = program.children_map()
        self.depth = program.depth_of()
        self.base = program.base_z()
        self.attrs = attributes(program)
        self.statement_index = {l.name: i for i, l in enumerate(program.layers)}


@dataclass(frozen=True, eq=False)
class LayerValue:
    tree: _Tree
    layer: Layer


def subject_of(record) -> Subject:
    """The ``Subject`` of a ``BuildingRecord``."""
    return Subject(record.program, {k: getattr(record, k, None) for k in RECORD_FIELDS})


def _is_null(node) -> bool:
    return isinstance(node, Const) and node.value is None


def _kind(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, (int, float)):
        return "number"
    if isinstance(v, str):
        return "text"
    if isinstance(v, LayerValue):
        return "layer"
    if isinstance(v, (list, tuple)):
        return "list"
    return type(v).__name__


class _Evaluator:
    def __init__(self, text: str, subject: Subject):
        self.text = text
        self.subject = subject
        self.tree = _Tree(subject.program) if subject.program is not None else None

    def fail(self, msg: str, col: int):
        return FilterError(msg, col, self.text)

    # --- nodes -------------------------------------------------------------------------------
    def ev(self, node, env: dict):
        t = type(node)
        if t is Const:
            return node.value
        if t is Var:
            return env[node.name]
        if t is Attr:
            return self.attr(node)
        if t is Field:
            return self.field(self.ev(node.obj, env), node)
        if t is Unary:
            v = self.ev(node.operand, env)
            if node.op == "not":
                return not self.truth(v, node.col)
            if v is None:
                return None
            self.need_number(v, node.col, "-")
            return -v
        if t is Binary:
            return self.binary(node, env)
        if t is ListLit:
            return [self.ev(x, env) for x in node.items]
        if t is Call:
            return self.call(node, env)
        if t is Quant:
            return self.quant(node, env)
        raise AssertionError(f"unknown node {node!r}")

    def attr(self, node: Attr):
        name = node.name
        if name in RECORD_FIELDS:
            v = self.subject.values.get(name)
            return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v
        if self.tree is None:
            return None
        if name == "root":
            return LayerValue(self.tree, self.tree.order[0]) if self.tree.order else None
        v = self.tree.attrs[name]
        return v if v is None or isinstance(v, str) else float(v)

    def field(self, obj, node: Field):
        if obj is None:
            return None
        if not isinstance(obj, LayerValue):
            raise self.fail(f"'.{node.name}' needs a layer, got a {_kind(obj)}", node.col)
        tree, layer, f = obj.tree, obj.layer, node.name
        if f == "h":
            return float(layer.h)
        if f == "area":
            return abs(layer.area)
        if f == "perimeter":
            return float(layer.perimeter)
        if f == "depth":
            return float(tree.depth[layer.name])
        if f == "children":
            return float(len(tree.children.get(layer.name, [])))
        if f == "top":
            return tree.base[layer.name] + layer.h - tree.program.ground_z
        if f == "base":
            return tree.base[layer.name] - tree.program.ground_z
        if f == "vertices":
            return float(len(layer.contour))
        if f == "index":
            return float(tree.index[layer.name])
        if f == "name":
            return layer.name
        if f == "parent":
            return None if layer.parent is None else LayerValue(tree, tree.by_name[layer.parent])
        if f in ("roof", "pitch", "rise"):
            i = tree.statement_index[layer.name]
            return tree.attrs["roofs"][i] if f == "roof" else float(tree.attrs[f + ("es" if f == "pitch" else "s")][i])
        raise AssertionError(f)

    def truth(self, v, col: int) -> bool:
        if v is None:
            return False
        if isinstance(v, bool):
            return v
        raise self.fail(f"expected a condition (true/false), got a {_kind(v)}", col)

    def need_number(self, v, col: int, op: str) -> None:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(f"'{op}' needs numbers, got a {_kind(v)}", col)

    def binary(self, node: Binary, env: dict):
        op = node.op
        if op == "and":
            return self.truth(self.ev(node.left, env), node.col) and self.truth(self.ev(node.right, env), node.col)
        if op == "or":
            return self.truth(self.ev(node.left, env), node.col) or self.truth(self.ev(node.right, env), node.col)
        a, b = self.ev(node.left, env), self.ev(node.right, env)
        if op == "in":
            return a is not None and any(self.equal(a, x, node.col) for x in b)
        if op in ("==", "!="):
            literal_null = _is_null(node.left) or _is_null(node.right)
            if literal_null:  # "x == null" / "x != null" ask whether a value is missing
                eq = a is None and b is None
                return eq if op == "==" else not eq
            if a is None or b is None:
                return False
            eq = self.equal(a, b, node.col)
            return eq if op == "==" else not eq
        if a is None or b is None:
            return False if op in ("<", "<=", ">", ">=") else None
        if op in ("<", "<=", ">", ">="):
            if not ((_kind(a) == _kind(b) == "number") or (_kind(a) == _kind(b) == "text")):
                raise self.fail(f"cannot compare a {_kind(a)} with a {_kind(b)} using '{op}'", node.col)
            return {"<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b}[op]
        self.need_number(a, node.col, op)
        self.need_number(b, node.col, op)
        if op == "+":
            return a + b
        if op == "-":
            return a - b
        if op == "*":
            return a * b
        if b == 0:
            return None  # division by zero: unknown, like a missing value
        return a / b if op == "/" else math.fmod(a, b)

    def equal(self, a, b, col: int) -> bool:
        ka, kb = _kind(a), _kind(b)
        if ka == "layer" and kb == "layer":
            return a.layer.name == b.layer.name and a.tree is b.tree
        if ka != kb:
            raise self.fail(f"cannot compare a {ka} with a {kb} using '=='", col)
        return a == b

    def call(self, node: Call, env: dict):
        args = [self.ev(a, env) for a in node.args]
        if node.name == "layer":
            n = args[0]
            if n is None or self.tree is None:
                return None
            self.need_number(n, node.col, "layer()")
            if n != int(n):
                raise self.fail("layer(n) needs a whole number (breadth-first index, 1-based)", node.col)
            n = int(n)
            return LayerValue(self.tree, self.tree.order[n - 1]) if 1 <= n <= len(self.tree.order) else None
        if node.name == "children":
            raise self.fail("children(L) is a list of layers: use it in any/all/count(c in children(L): ...)"
                            " or write L.children for the number of children", node.col)
        if any(a is None for a in args):
            return None
        for a in args:
            self.need_number(a, node.col, f"{node.name}()")
        if node.name == "abs":
            return abs(args[0])
        return min(args) if node.name == "min" else max(args)

    def members(self, src, env: dict) -> list[LayerValue]:
        if self.tree is None:
            return []
        tree = self.tree
        if src.kind == "layers":
            return [LayerValue(tree, l) for l in tree.order]
        if src.kind == "roots":
            return [LayerValue(tree, l) for l in tree.order if l.parent is None]
        of = self.ev(src.arg, env)
        if of is None:
            return []
        if not isinstance(of, LayerValue):
            raise self.fail(f"children() needs a layer, got a {_kind(of)}", src.col)
        return [LayerValue(tree, tree.by_name[n]) for n in tree.children.get(of.layer.name, [])]

    def quant(self, node: Quant, env: dict):
        items = self.members(node.source, env)
        if self.tree is None and node.kind != "count":
            return None if node.kind in ("sum", "min", "max") else False
        vals = []
        for item in items:
            inner = dict(env)
            inner[node.var] = item
            vals.append(True if node.body is None else self.ev(node.body, inner))
        if node.kind in ("any", "all", "count"):
            flags = [self.truth(v, node.col) for v in vals]
            if node.kind == "count":
                return float(sum(flags)) if self.tree is not None else None
            return any(flags) if node.kind == "any" else all(flags)
        nums = [v for v in vals if v is not None]
        for v in nums:
            self.need_number(v, node.col, f"{node.kind}()")
        if node.kind == "sum":
            return float(sum(nums))
        return (min(nums) if node.kind == "min" else max(nums)) if nums else None


class Expression:
    """A parsed filter expression; call it on a ``Subject`` or a ``BuildingRecord``."""

    def __init__(self, text: str):
        self.text = text
        self.tree = parse_expression(text)

    def evaluate(self, subject: Subject):
        """The expression's value (a boolean for a condition)."""
        return _Evaluator(self.text, subject).ev(self.tree, {})

    def matches(self, subject: Subject) -> bool:
        v = self.evaluate(subject)
        if v is None:
            return False
        if not isinstance(v, bool):
            raise FilterError(f"the expression gives a {_kind(v)}, not a condition (true/false)", 1, self.text)
        return v

    def __call__(self, record) -> bool:
        return self.matches(record if isinstance(record, Subject) else subject_of(record))

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"


def compile_filter(text: str) -> Expression:
    """Parse ``text``; raises ``FilterError`` (with the column) for a bad expression."""
    return Expression(text)


def filter_records(records, predicate) -> list:
    """The records for which ``predicate`` holds. ``predicate`` is an expression string, an
    ``Expression``, or any callable taking a ``BuildingRecord`` and returning a bool."""
    if isinstance(predicate, str):
        predicate = compile_filter(predicate)
    if not callable(predicate):
        raise TypeError(f"predicate must be an expression string or a callable, got {type(predicate).__name__}")
    return [r for r in records if predicate(r)]
