"""Tokens and the grammar FSM: bijection on quantised programs, FSM validity, speed-independent checks."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arcpro_geo.dsl import (
    GRAMMAR, GrammarFSM, Layer, Normalization, Program, ProgramSyntaxError, Roof, Tolerance, canonicalize,
    check_program, decode, encode, paper_grammar, quantize_program, repair_program,
)
from arcpro_geo.dsl.fsm import FIELD_OF_PHASE, PH_ERROR, n_phases
from arcpro_geo.dsl.grammar import EDGE_ROOFS, FLAT_GRAMMAR, find_grammar

GRAMMARS = pytest.mark.parametrize("g", [GRAMMAR, FLAT_GRAMMAR], ids=["roofs", "flat"])

UNIT_TOL = Tolerance.for_scale(1.0)


def _bins(n_bins):
    return st.integers(min_value=0, max_value=n_bins - 1)


@st.composite
def token_programs(draw, grammar=GRAMMAR):
    """Quantised programs drawn directly in token space (any contour, any BFS tree)."""
    g = grammar
    n_layers = draw(st.integers(1, 6))
    parents = [0]
    for i in range(2, n_layers + 1):
        parents.append(draw(st.integers(parents[-1], i - 1)))
    layers = []
    for i, pi in enumerate(parents, start=1):
        nv = draw(st.integers(3, g.max_vertices))
        pts = tuple((g.dequantize("x", draw(_bins(g.n_bins))), g.dequantize("y", draw(_bins(g.n_bins)))) for _ in range(nv))
        roof = None
        if g.has_roofs:
            kind = draw(st.sampled_from(g.roof_types))
            if kind != "flat":
                edge = draw(st.integers(0, nv - 1)) if kind in EDGE_ROOFS else 0
                roof = Roof(kind, g.dequantize("rise", draw(_bins(g.n_bins))), edge)
        layers.append(Layer(f"L{i}", None if pi == 0 else f"L{pi}", g.dequantize("h", draw(_bins(g.n_bins))), pts, roof))
    return Program(g.dequantize("z", draw(_bins(g.n_bins))), tuple(layers))


@settings(max_examples=300, deadline=None)
@given(token_programs())
def test_encode_decode_is_a_bijection_on_quantised_programs(q):
    toks = encode(q)
    assert decode(toks) == q
    assert encode(decode(toks)) == toks
    assert GrammarFSM().accepts(toks)
    assert len(toks) <= GRAMMAR.max_sequence_length


@settings(max_examples=100, deadline=None)
@given(token_programs(FLAT_GRAMMAR))
def test_bijection_holds_for_the_flat_grammar(q):
    toks = encode(q, FLAT_GRAMMAR)
    assert decode(toks, FLAT_GRAMMAR) == q and encode(decode(toks, FLAT_GRAMMAR), FLAT_GRAMMAR) == toks
    assert GrammarFSM(FLAT_GRAMMAR).accepts(toks)
    assert len(toks) <= FLAT_GRAMMAR.max_sequence_length


@settings(max_examples=100, deadline=None)
@given(token_programs(paper_grammar()))
def test_bijection_holds_for_the_paper_grammar(q):
    g = paper_grammar()
    assert decode(encode(q, g), g) == q


def test_longest_program_fits_max_sequence_length():
    for g in (GRAMMAR, FLAT_GRAMMAR):
        c = tuple((g.dequantize("x", k), g.dequantize("y", k * k % g.n_bins)) for k in range(g.max_vertices))
        roof = Roof("gable", 0.1, g.max_vertices - 1) if g.has_roofs else None
        layers = tuple(Layer(f"L{i}", None, 0.5, c, roof) for i in range(1, g.max_layers + 1))
        q = quantize_program(Program(0.0, layers), g)
        assert len(encode(q, g)) == g.max_sequence_length


def test_flat_grammar_is_grammar_1_and_roof_tokens_follow_it():
    assert FLAT_GRAMMAR.version == "arcpro-grammar/1" and FLAT_GRAMMAR.vocab_hash == "c3809c812bf07380"
    assert GRAMMAR.version == "arcpro-grammar/2" and GRAMMAR.vocab_hash != FLAT_GRAMMAR.vocab_hash
    assert GRAMMAR.names[:FLAT_GRAMMAR.vocab_size] == FLAT_GRAMMAR.names
    assert [GRAMMAR.names[GRAMMAR.roof_token(t)] for t in GRAMMAR.roof_types] == [
        "<Flat>", "<Shed>", "<Gable>", "<Hip>", "<Pyramid>"]
    assert GRAMMAR.names[GRAMMAR.edge_token(3)] == "<E3>" and GRAMMAR.edge_index(GRAMMAR.edge_token(3)) == 3
    assert GRAMMAR.roof0 >= GRAMMAR.num0 + GRAMMAR.n_bins
    assert n_phases(FLAT_GRAMMAR) == 16 and n_phases(GRAMMAR) == 20
    assert find_grammar("arcpro-grammar/1", "c3809c812bf07380") is FLAT_GRAMMAR
    assert find_grammar("arcpro-grammar/2", GRAMMAR.vocab_hash) is GRAMMAR
    assert find_grammar("arcpro-grammar/9", GRAMMAR.vocab_hash) is None
    # a flat program has the same tokens in both grammars but for the <Flat> clause
    p = Program(0.0, (Layer("L1", None, 0.5, ((-0.2, -0.2), (0.2, -0.2), (0.0, 0.2))),))
    t1, t2 = encode(p, FLAT_GRAMMAR), encode(p, GRAMMAR)
    assert t2 == t1[:-1] + [GRAMMAR.roof_token("flat"), GRAMMAR.eos]
    with pytest.raises(ProgramSyntaxError, match="has no roof tokens"):
        encode(Program(0.0, (Layer("L1", None, 0.5, p.layers[0].contour, Roof("hip", 0.1)),)), FLAT_GRAMMAR)


def test_roof_clause_tokens_and_canonical_edges():
    g = GRAMMAR
    c = ((0.1, 0.1), (-0.3, -0.2), (0.3, -0.2))     # lowest (y, x) vertex is index 1
    p = Program(0.0, (Layer("A", None, 0.4, c, Roof("gable", 0.2, 2)),))  # edge (0.3,-0.2)->(0.1,0.1)
    q = canonicalize(p)
    assert q.layers[0].contour[0] == (-0.3, -0.2) and q.layers[0].roof == Roof("gable", 0.2, 1)
    assert q.layers[0].contour[1:3] == ((0.3, -0.2), (0.1, 0.1))
    toks = encode(q)
    assert toks[-4:] == [g.roof_token("gable"), g.num0 + g.quantize("rise", 0.2), g.edge_token(1), g.eos]
    hip = Program(0.0, (Layer("L1", None, 0.4, q.layers[0].contour, Roof("hip", 0.2)),))
    assert encode(hip)[-3:] == [g.roof_token("hip"), g.num0 + g.quantize("rise", 0.2), g.eos]
    assert abs(quantize_program(hip).layers[0].roof.rise - 0.2) <= g.bin_width("rise") / 2 + 1e-12
    fsm = GrammarFSM()
    s = fsm.initial(1)
    for t in toks[:-2]:
        s = fsm.step(s, [t])
    m = fsm.mask(s)[0]
    assert m[g.edge0:g.edge0 + 3].all() and not m[g.edge0 + 3:g.edge0 + g.max_vertices].any()
    with pytest.raises(ProgramSyntaxError, match="roof edge"):
        decode(toks[:-2] + [g.edge_token(3), g.eos])
    norm = Normalization((10.0, 20.0, 1.0), 40.0)
    world = norm.program_from_unit(q)
    assert world.layers[0].roof == Roof("gable", 0.2 * 40.0, 1)
    assert norm.program_to_unit(world).layers[0].roof.rise == pytest.approx(0.2)


def test_quantisation_error_is_at_most_half_a_bin():
    p = Program(-0.123, (Layer("L1", None, 0.456, ((-0.3, -0.2), (0.31, -0.2), (0.3, 0.27), (-0.3, 0.2))),))
    q = quantize_program(p)
    for field, a, b in [("z", p.ground_z, q.ground_z), ("h", p.layers[0].h, q.layers[0].h)]:
        assert abs(a - b) <= GRAMMAR.bin_width(field) / 2 + 1e-12
    for (x, y), (qx, qy) in zip(p.layers[0].contour, q.layers[0].contour):
        assert abs(x - qx) <= GRAMMAR.bin_width("x") / 2 + 1e-12
        assert abs(y - qy) <= GRAMMAR.bin_width("y") / 2 + 1e-12


def test_token_table_is_derived_from_the_grammar():
    g = GRAMMAR
    assert g.names[g.bos] == "<BOS>" and g.names[g.eos] == "<EOS>" and g.names[g.pad] == "<PAD>"
    assert g.names[g.layer_token(3)] == "<L3>"
    assert g.names[g.num0] == "<N0>" and g.names[g.num0 + g.n_bins - 1] == f"<N{g.n_bins - 1}>"
    assert g.vocab_size == 3 + 6 + g.max_layers + g.n_bins + len(g.roof_types) + g.max_vertices
    assert FLAT_GRAMMAR.vocab_size == 3 + 6 + g.max_layers + g.n_bins
    assert paper_grammar().vocab_hash != g.vocab_hash
    assert paper_grammar().bin_width("x") == pytest.approx(0.02)


@GRAMMARS
def test_fsm_rejects_what_the_grammar_forbids(g):
    fsm = GrammarFSM(g)
    n = g.num0 + 10
    r = [g.roof_token("flat")] if g.has_roofs else []
    good = [g.bos, g.ground, g.set_ground, n, g.end_z, g.layer_token(1), g.create_layer, g.ground, n, g.end_h]
    good += [n, n, g.end_p] * 3 + r + [g.eos]
    assert fsm.accepts(good)
    assert not fsm.accepts(good[:-1])  # no EOS
    two_vertices = good[:10] + [n, n, g.end_p] * 2 + r + [g.eos]
    assert not fsm.accepts(two_vertices)
    wrong_label = good[:5] + [g.layer_token(2)] + good[6:]
    assert not fsm.accepts(wrong_label)
    self_parent = good[:-1] + [g.layer_token(2), g.create_layer, g.layer_token(2), n, g.end_h] + [n, n, g.end_p] * 3 + r + [g.eos]
    assert not fsm.accepts(self_parent)
    child = good[:-1] + [g.layer_token(2), g.create_layer, g.layer_token(1), n, g.end_h] + [n, n, g.end_p] * 3 + r
    assert fsm.accepts(child + [g.eos])
    # breadth-first: after a child of L1, a new root is not allowed
    root_after_child = child + [g.layer_token(3), g.create_layer, g.ground, n, g.end_h] + [n, n, g.end_p] * 3 + r + [g.eos]
    assert not fsm.accepts(root_after_child)
    with pytest.raises(ProgramSyntaxError, match="token 5"):
        decode(wrong_label, g)
    if g.has_roofs:
        assert not fsm.accepts(good[:-2] + [g.eos])                        # no roof clause
        gable = good[:-2] + [g.roof_token("gable"), n, g.edge_token(2), g.eos]
        assert fsm.accepts(gable) and decode(gable, g).layers[0].roof.edge == 2
        assert not fsm.accepts(good[:-2] + [g.roof_token("gable"), n, g.edge_token(3), g.eos])  # 3 vertices
        assert not fsm.accepts(good[:-2] + [g.roof_token("gable"), n, g.eos])                 # no edge
        assert not fsm.accepts(good[:-2] + [g.roof_token("hip"), n, g.edge_token(0), g.eos])  # hip: no edge
        assert fsm.accepts(good[:-2] + [g.roof_token("pyramid"), n, g.eos])
        assert not fsm.accepts(good[:-2] + [g.roof_token("shed"), g.edge_token(0), g.eos])    # no rise


@GRAMMARS
def test_fsm_enforces_vertex_and_layer_limits(g):
    fsm = GrammarFSM(g)
    n = g.num0
    seq = [g.bos, g.ground, g.set_ground, n, g.end_z, g.layer_token(1), g.create_layer, g.ground, n, g.end_h]
    seq += [n, n, g.end_p] * g.max_vertices
    s = fsm.initial(1)
    for t in seq:
        s = fsm.step(s, [t])
    m = fsm.mask(s)[0]
    assert not m[g.num0:g.num0 + g.n_bins].any(), "no vertex beyond max_vertices"
    r = []
    if g.has_roofs:
        assert m[g.roof0:g.roof0 + len(g.roof_types)].all() and not m[g.eos]
        r = [g.roof_token("flat")]
        s = fsm.step(s, r)
        m = fsm.mask(s)[0]
    assert m[g.eos] and m[g.layer_token(2)]
    assert fsm.accepts(seq + r + [g.eos])
    assert not fsm.accepts(seq + [n, n, g.end_p] + r + [g.eos])


def test_numeric_phases_name_their_fields():
    g, fsm = GRAMMAR, GrammarFSM()
    c = ((-0.2, -0.2), (0.2, -0.2), (0.0, 0.2))
    p = Program(0.0, (Layer("L1", None, 0.5, c, Roof("shed", 0.1, 1)), Layer("L2", "L1", 0.2, c, Roof("hip", 0.1))))
    toks = encode(p)
    fields = [FIELD_OF_PHASE.get(ph) for ph in fsm.field_phases(toks)]
    numeric = [f for t, f in zip(toks, fields) if g.is_numeric(t)]
    assert numeric == ["z", "h", "x", "y", "x", "y", "x", "y", "rise", "h", "x", "y", "x", "y", "x", "y", "rise"]


@GRAMMARS
def test_thousands_of_random_fsm_walks_decode_to_valid_programs(g):
    fsm = GrammarFSM(g)
    rng = np.random.default_rng(1234)
    n_ok, roofs = 0, set()
    for _ in range(4):
        for toks in fsm.random_walk(rng, 256):
            assert fsm.accepts(toks) and len(toks) <= g.max_sequence_length
            q = decode(toks, g)
            assert encode(q, g) == toks
            prog = repair_program(q, UNIT_TOL)
            check_program(prog, UNIT_TOL)
            roofs |= {l.roof.type for l in prog.layers if l.roof is not None}
            n_ok += 1
    assert n_ok == 1024
    assert roofs == (set(g.roof_types) - {"flat"})


@GRAMMARS
def test_mask_is_vectorised_over_mixed_prefixes(g):
    fsm = GrammarFSM(g)
    rng = np.random.default_rng(0)
    walks = fsm.random_walk(rng, 64)
    # replay each walk one token at a time in a single batch; every chosen token must be allowed
    T = max(len(w) for w in walks)
    padded = np.array([w + [g.pad] * (T - len(w)) for w in walks])
    s = fsm.initial(len(walks))
    for t in range(T):
        m = fsm.mask(s)
        assert m[np.arange(len(walks)), padded[:, t]].all()
        s = fsm.step(s, padded[:, t])
    assert (s.phase != PH_ERROR).all() and s.done.all()


def test_normalisation_round_trip_and_unit_cube():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(500, 3)) * [30, 10, 5] + [85000, 447500, 2]
    for canonical in (False, True):
        n = Normalization.from_points(pts, canonical_frame=canonical)
        u = n.points_to_unit(pts)
        assert u.min() >= -0.5 - 1e-6 and u.max() <= 0.5 + 1e-6
        assert np.allclose(n.points_from_unit(u), pts, atol=1e-3)
        assert Normalization.from_json(n.to_json()) == n
    p = Program(1.5, (Layer("L1", None, 6.0, ((84990.0, 447490.0), (85010.0, 447490.0), (85010.0, 447510.0))),))
    n = Normalization.from_points(pts, canonical_frame=True)
    back = n.program_from_unit(n.program_to_unit(p))
    assert back.ground_z == pytest.approx(1.5) and back.layers[0].h == pytest.approx(6.0)
    assert np.allclose(back.layers[0].contour, p.layers[0].contour, atol=1e-6)


def test_canonical_frame_aligns_a_rotated_rectangle():
    rng = np.random.default_rng(5)
    xy = rng.uniform([-20, -5], [20, 5], size=(400, 2))
    a = math.radians(33)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    pts = np.column_stack([xy @ R.T, rng.uniform(0, 10, 400)])
    n = Normalization.from_points(pts, canonical_frame=True)
    assert abs(abs(n.angle) - a) < 0.05 or abs(abs(n.angle) - (math.pi / 2 - a)) < 0.05


def test_canonicalize_is_unique_for_reordered_trees():
    a = Program(0.0, (
        Layer("A", None, 0.3, ((-0.4, -0.4), (0.4, -0.4), (0.4, 0.4), (-0.4, 0.4))),
        Layer("B", "A", 0.2, ((0.1, 0.1), (0.3, 0.1), (0.3, 0.3), (0.1, 0.3))),
        Layer("C", "A", 0.2, ((-0.3, -0.3), (-0.1, -0.3), (-0.1, -0.1), (-0.3, -0.1))),
    ))
    b = Program(0.0, (
        a.layers[0],
        Layer("X", "A", 0.2, ((-0.1, -0.3), (-0.1, -0.1), (-0.3, -0.1), (-0.3, -0.3))),
        Layer("Y", "A", 0.2, ((0.3, 0.3), (0.1, 0.3), (0.1, 0.1), (0.3, 0.1))),
    ))
    assert canonicalize(a) == canonicalize(b)
    assert canonicalize(a).layers[1].contour[0] == (-0.3, -0.3)


@GRAMMARS
def test_decoder_and_fsm_accept_exactly_the_same_sequences(g):
    fsm = GrammarFSM(g)
    rng = np.random.default_rng(99)
    walks = fsm.random_walk(rng, 200)
    n_rejected = 0
    special = [g.eos, g.end_p, g.layer_token(2)]
    if g.has_roofs:
        special += [g.roof0 + i for i in range(len(g.roof_types))] + [g.edge0, g.edge0 + 3, g.edge0 + g.max_vertices - 1]
    for w in walks:
        decode(w, g)
        for _ in range(5):
            m = list(w)
            kind = rng.integers(3)
            at = int(rng.integers(len(m)))
            # half the replacements draw from the structural tokens, so roof clauses get mutated too
            new = int(rng.integers(g.vocab_size)) if rng.random() < 0.5 else int(rng.choice(special))
            if kind == 0:
                m[at] = new
            elif kind == 1:
                del m[at]
            else:
                m.insert(at, new)
            ok = fsm.accepts(m)
            try:
                decode(m, g)
                decoded = True
            except ProgramSyntaxError:
                decoded = False
            assert ok == decoded, (m, ok)
            n_rejected += not ok
    assert n_rejected > 100


def test_repair_keeps_roofs_valid_and_says_so():
    sq = ((0.0, 0.0), (0.0, 0.0), (0.4, 0.0), (0.4, 0.4), (0.0, 0.4))       # a duplicate vertex
    p = Program(0.0, (
        Layer("L1", None, 0.3, sq, Roof("gable", 0.2, 4)),                   # edge 4: (0, .4) -> (0, 0)
        Layer("L2", "L1", 0.1, ((0.1, 0.1), (0.2, 0.1), (0.2, 0.2)), Roof("hip", 50.0, 2)),
        Layer("L3", "L1", 0.1, ((0.1, 0.25), (0.3, 0.25), (0.3, 0.35)), Roof("shed", -1.0, 0)),
        Layer("L4", "L1", 0.1, ((0.25, 0.1), (0.35, 0.1), (0.35, 0.2)), Roof("flat", 0.3, 0)),
        Layer("L5", None, 0.2, ((1.0, 0.0), (1.4, 0.0), (1.4, 0.1), (1.1, 0.1), (1.1, 0.3), (1.0, 0.3)),
              Roof("pyramid", 0.1)),                                        # an L: not convex
    ))
    notes: list[str] = []
    q = repair_program(p, UNIT_TOL, notes=notes)
    check_program(q, UNIT_TOL)
    by_start = {l.contour[0]: l for l in q.layers}
    l1 = by_start[(0.0, 0.0)]
    assert len(l1.contour) == 4 and l1.roof.type == "gable"
    k = l1.roof.edge
    assert {l1.contour[k], l1.contour[(k + 1) % 4]} == {(0.0, 0.4), (0.0, 0.0)}  # the same wall
    assert by_start[(0.1, 0.1)].roof == Roof("hip", pytest.approx(1.0), 0)        # 10 x extent 0.1
    assert by_start[(0.1, 0.25)].roof is None and by_start[(0.25, 0.1)].roof is None
    assert by_start[(1.0, 0.0)].roof == Roof("gable", 0.1, 0)                     # longest edge
    text = "\n".join(notes)
    assert "L1: gable roof edge 4 moved to" in text and "L2: hip roof rise 50.0 clipped" in text
    assert "edge 2 dropped" in text and "L3: shed roof with rise -1.0 made flat" in text
    assert "L4: flat roof's rise and edge dropped" in text
    assert "L5: pyramid roof on a non-convex contour made a gable along edge 0" in text
    assert repair_program(q, UNIT_TOL, notes=(again := [])) == q and again == []


def test_docs_token_tables_are_generated_from_the_grammar():
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "dsl_tables.py"
    spec = importlib.util.spec_from_file_location("dsl_tables", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text = mod.DOC.read_text(encoding="utf-8")
    assert mod.updated(text) == text, "docs/dsl.md token tables are stale: run scripts/dsl_tables.py"
    assert "| 127 | `<Gable>` |" in text and "vocab hash `c3809c812bf07380`" in text
