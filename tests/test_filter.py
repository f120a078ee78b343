"""The filter language: every query selects exactly the records a direct Python computation over
the programs selects; bad expressions are errors that name the column."""
from __future__ import annotations

import random

import pytest

from arcpro_geo.dsl import Layer, Program, check_program
from arcpro_geo.export.filter import FilterError, compile_filter, filter_records
from arcpro_geo.export.filter_lang import MAX_NESTING
from arcpro_geo.export.records import BuildingRecord
from test_export_fixtures import fixture_records


def random_program(rng: random.Random) -> Program:
    """A random tree of nested rectangles: each layer gets 0-2 children splitting its inner
    area side by side, so the program is always valid."""
    layers: list[Layer] = []
    x0, y0 = rng.uniform(0, 100), rng.uniform(0, 100)
    roots = rng.choice([1, 1, 1, 2])
    queue = []
    for r in range(roots):
        w, d = rng.uniform(8, 30), rng.uniform(8, 30)
        box = (x0 + 40 * r, y0, x0 + 40 * r + w, y0 + d)
        queue.append((None, box, 1))
    while queue:
        parent, (a, b, c, d), depth = queue.pop(0)
        name = f"L{len(layers) + 1}"
        layers.append(Layer(name, parent, round(rng.uniform(2, 15), 2), ((a, b), (c, b), (c, d), (a, d))))
        n = rng.choice([0, 1, 1, 2]) if depth < 3 and len(layers) < 8 else 0
        inset = 1.0
        while n and ((c - a - 2 * inset) / n < 4 or d - b < 6):
            n -= 1
        width = (c - a - 2 * inset) / max(n, 1)
        for k in range(n):
            lo = a + inset + k * width + 0.5
            queue.append((name, (lo, b + inset, lo + width - 1.0, d - inset), depth + 1))
    p = Program(round(rng.uniform(-2, 5), 2), tuple(layers))
    check_program(p)
    return p


def make_records(n: int = 60) -> list[BuildingRecord]:
    rng = random.Random(7)
    recs = fixture_records()
    for i in range(n):
        recs.append(BuildingRecord(id=f"r{i}", program=random_program(rng),
                                   verdict=rng.choice(["ok", "ok", "degraded"]),
                                   fit_rmse=rng.choice([None, rng.uniform(0, 1)])))
    return recs


def _top(p: Program, l: Layer) -> float:
    return p.top_z()[l.name] - p.ground_z


def _has(r) -> bool:
    return r.program is not None


CASES = [
    ("layers >= 2 and max_height > 20",
     lambda r: _has(r) and len(r.program.layers) >= 2 and r.program.max_height > 20),
    ("layers == 2 and layer(2).h > layer(1).h",  # the paper's example query
     lambda r: _has(r) and len(r.program.layers) == 2 and r.program.bfs()[1].h > r.program.bfs()[0].h),
    ("any(l in layers: l.h > 10)", lambda r: _has(r) and any(l.h > 10 for l in r.program.layers)),
    ("all(c in children(root): c.h < 5)",
     lambda r: _has(r) and all(r.program.layer(c).h < 5 for c in r.program.children_map()[r.program.bfs()[0].name])),
    ("count(l in layers: l.depth == 2) >= 2",
     lambda r: _has(r) and sum(d == 2 for d in r.program.depth_of().values()) >= 2),
    ("depth >= 3 or roots > 1", lambda r: _has(r) and (r.program.depth >= 3 or len(r.program.roots()) > 1)),
    ("verdict == \"degraded\"", lambda r: r.verdict == "degraded"),
    ("not (verdict == 'ok')", lambda r: r.verdict != "ok"),
    ("fit_rmse < 0.5", lambda r: r.fit_rmse is not None and r.fit_rmse < 0.5),
    ("fit_rmse == null", lambda r: r.fit_rmse is None),
    ("fit_rmse != null and fit_rmse != 0.333", lambda r: r.fit_rmse is not None),
    ("fit_rmse != 0.333", lambda r: r.fit_rmse is not None),  # null compares false, as in SQL
    ("any(l in layers: l.parent.h > l.h)",
     lambda r: _has(r) and any(l.parent and r.program.layer(l.parent).h > l.h for l in r.program.layers)),
    ("max(l in layers: l.top) - min(l in layers: l.top) > 5",
     lambda r: _has(r) and max(_top(r.program, l) for l in r.program.layers) - min(_top(r.program, l) for l in r.program.layers) > 5),
    ("sum(l in roots: l.area) == footprint_area and footprint_area > 300",
     lambda r: _has(r) and sum(abs(l.area) for l in r.program.roots()) > 300),
    ("any(l in layers: l.children >= 2 and all(c in children(l): c.area < l.area / 2))",
     lambda r: _has(r) and any(
         len(ch := r.program.children_map()[l.name]) >= 2 and all(abs(r.program.layer(c).area) < abs(l.area) / 2 for c in ch)
         for l in r.program.layers)),
    ("vertices > 4 * layers", lambda r: _has(r) and r.program.total_vertices > 4 * len(r.program.layers)),
    ("ground_z + max_height > 15 and -ground_z < 0", lambda r: _has(r) and r.program.ground_z + r.program.max_height > 15 and r.program.ground_z > 0),
    ("verdict in ['skipped', 'failed']", lambda r: r.verdict in ("skipped", "failed")),
    ("layer(3).parent == root", lambda r: _has(r) and len(r.program.layers) >= 3 and r.program.bfs()[2].parent == r.program.bfs()[0].name),
]


@pytest.mark.parametrize("expr,direct", CASES, ids=[c[0] for c in CASES])
def test_expression_selects_what_python_selects(expr, direct):
    records = make_records()
    got = [r.id for r in filter_records(records, expr)]
    want = [r.id for r in records if direct(r)]
    assert got == want
    assert 0 < len(want) < len(records) or expr.startswith("fit_rmse ==")  # the query discriminates


def test_callable_predicate():
    records = make_records(10)
    assert filter_records(records, lambda r: r.verdict == "ok") == [r for r in records if r.verdict == "ok"]
    assert filter_records(records, compile_filter("layers > 1")) == filter_records(records, "layers > 1")
    with pytest.raises(TypeError):
        filter_records(records, 42)


@pytest.mark.parametrize("expr,col,fragment", [
    ("layers >= 2 and heigth > 3", 17, "known attributes: azimuth, depth"),
    ("layers = 2", 8, "use =="),
    ("any(l in layers: l.foo > 1)", 20, "layer fields: h, area"),
    ("(layers > 2", 12, "expected ')'"),
    ("layers > 2 3", 12, "after a complete expression"),
    ("verdict > 3", 9, "cannot compare a text with a number"),
    ("frobnicate(2)", 1, "unknown function 'frobnicate'"),
    ("any(layers > 2)", 1, "any(x in layers: condition)"),
    ("1 < layers < 3", 12, "cannot be chained"),
    ("count(l in height: l.h)", 12, "ranges over 'layers'"),
    ("layers + 1", 1, "not a condition"),
    ("layer(1.5).h > 0", 1, "whole number"),
    ("", 1, "empty expression"),
    ("layers > 2 and l.h > 3", 16, "unknown name 'l'"),
])
def test_bad_expressions_name_the_column(expr, col, fragment):
    records = make_records(3)
    with pytest.raises(FilterError) as e:
        filter_records(records, expr)
    assert e.value.column == col, str(e.value)
    assert fragment in str(e.value)
    assert f"column {col}" in str(e.value)


def test_hostile_expressions_are_bounded():
    with pytest.raises(FilterError, match="nested deeper"):
        compile_filter("(" * (MAX_NESTING + 5) + "1" + ")" * (MAX_NESTING + 5))
    with pytest.raises(FilterError, match="nested deeper"):
        compile_filter("not " * 500 + "true")
    with pytest.raises(FilterError, match="longer than"):
        compile_filter("layers > 1 and " * 1000 + "true")
    with pytest.raises(FilterError, match="unknown function '__import__'"):  # never reaches Python
        compile_filter("__import__('os').system('true')")
    with pytest.raises(FilterError, match="unexpected character"):
        compile_filter("layers > 1; print(1)")


def test_division_by_zero_is_unknown_not_a_crash():
    records = make_records(5)
    assert filter_records(records, "layers / 0 > 1") == []


def test_source_of_the_program_is_filterable():
    box = Program(0.0, (Layer("L1", None, 5.0, ((0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0))),))
    recs = [BuildingRecord(id=f"b{i}", program=box, source=s) for i, s in enumerate(["model", "roof_fit", "lod1", None])]
    assert [r.id for r in filter_records(recs, compile_filter('source == "roof_fit"'))] == ["b1"]
    # a building without a source (no program) matches no comparison, like every null value
    assert [r.id for r in filter_records(recs, compile_filter('source != "lod1" and verdict == "ok"'))] == ["b0", "b1"]
