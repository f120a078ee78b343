"""Tokens and the grammar FSM: bijection on quantised programs, FSM validity, speed-independent checks."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arcpro_geo.dsl import (
    GRAMMAR, GrammarFSM, Layer, Normalization, Program, ProgramSyntaxError, Tolerance, canonicalize,
    check_program, decode, encode, paper_grammar, quantize_program, repair_program,
)
from arcpro_geo.dsl.fsm import FIELD_OF_PHASE, PH_ERROR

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
        layers.append(Layer(f"L{i}", None if pi == 0 else f"L{pi}", g.dequantize("h", draw(_bins(g.n_bins))), pts))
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
@given(token_programs(paper_grammar()))
def test_bijection_holds_for_the_paper_grammar(q):
    g = paper_grammar()
    assert decode(encode(q, g), g) == q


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
    assert g.vocab_size == 3 + 6 + g.max_layers + g.n_bins
    assert paper_grammar().vocab_hash != g.vocab_hash
    assert paper_grammar().bin_width("x") == pytest.approx(0.02)


def test_fsm_rejects_what_the_grammar_forbids():
    g, fsm = GRAMMAR, GrammarFSM()
    n = g.num0 + 10
    good = [g.bos, g.ground, g.set_ground, n, g.end_z, g.layer_token(1), g.create_layer, g.ground, n, g.end_h]
    good += [n, n, g.end_p] * 3 + [g.eos]
    assert fsm.accepts(good)
    assert not fsm.accepts(good[:-1])  # no EOS
    two_vertices = good[:10] + [n, n, g.end_p] * 2 + [g.eos]
    assert not fsm.accepts(two_vertices)
    wrong_label = good[:5] + [g.layer_token(2)] + good[6:]
    assert not fsm.accepts(wrong_label)
    self_parent = good[:-1] + [g.layer_token(2), g.create_layer, g.layer_token(2), n, g.end_h] + [n, n, g.end_p] * 3 + [g.eos]
    assert not fsm.accepts(self_parent)
    child = good[:-1] + [g.layer_token(2), g.create_layer, g.layer_token(1), n, g.end_h] + [n, n, g.end_p] * 3
    assert fsm.accepts(child + [g.eos])
    # breadth-first: after a child of L1, a new root is not allowed
    root_after_child = child + [g.layer_token(3), g.create_layer, g.ground, n, g.end_h] + [n, n, g.end_p] * 3 + [g.eos]
    assert not fsm.accepts(root_after_child)
    with pytest.raises(ProgramSyntaxError, match="token 5"):
        decode(wrong_label)


def test_fsm_enforces_vertex_and_layer_limits():
    g, fsm = GRAMMAR, GrammarFSM()
    n = g.num0
    seq = [g.bos, g.ground, g.set_ground, n, g.end_z, g.layer_token(1), g.create_layer, g.ground, n, g.end_h]
    seq += [n, n, g.end_p] * g.max_vertices
    s = fsm.initial(1)
    for t in seq:
        s = fsm.step(s, [t])
    m = fsm.mask(s)[0]
    assert not m[g.num0:g.num0 + g.n_bins].any(), "no vertex beyond max_vertices"
    assert m[g.eos] and m[g.layer_token(2)]
    assert fsm.accepts(seq + [g.eos])
    assert not fsm.accepts(seq + [n, n, g.end_p, g.eos])


def test_numeric_phases_name_their_fields():
    g, fsm = GRAMMAR, GrammarFSM()
    p = Program(0.0, (Layer("L1", None, 0.5, ((-0.2, -0.2), (0.2, -0.2), (0.0, 0.2))),))
    toks = encode(p)
    fields = [FIELD_OF_PHASE.get(ph) for ph in fsm.field_phases(toks)]
    numeric = [f for t, f in zip(toks, fields) if g.is_numeric(t)]
    assert numeric == ["z", "h", "x", "y", "x", "y", "x", "y"]


def test_thousands_of_random_fsm_walks_decode_to_valid_programs():
    fsm = GrammarFSM()
    rng = np.random.default_rng(1234)
    n_ok = 0
    for _ in range(8):
        for toks in fsm.random_walk(rng, 256):
            assert fsm.accepts(toks)
            prog = repair_program(decode(toks), UNIT_TOL)
            check_program(prog, UNIT_TOL)
            n_ok += 1
    assert n_ok == 2048


def test_mask_is_vectorised_over_mixed_prefixes():
    fsm = GrammarFSM()
    rng = np.random.default_rng(0)
    walks = fsm.random_walk(rng, 64)
    # replay each walk one token at a time in a single batch; every chosen token must be allowed
    T = max(len(w) for w in walks)
    padded = np.array([w + [GRAMMAR.pad] * (T - len(w)) for w in walks])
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


def test_decoder_and_fsm_accept_exactly_the_same_sequences():
    g, fsm = GRAMMAR, GrammarFSM()
    rng = np.random.default_rng(99)
    walks = fsm.random_walk(rng, 200)
    n_rejected = 0
    for w in walks:
        decode(w)
        for _ in range(5):
            m = list(w)
            kind = rng.integers(3)
            at = int(rng.integers(len(m)))
            if kind == 0:
                m[at] = int(rng.integers(g.vocab_size))
            elif kind == 1:
                del m[at]
            else:
                m.insert(at, int(rng.integers(g.vocab_size)))
            ok = fsm.accepts(m)
            try:
                decode(m)
                decoded = True
            except ProgramSyntaxError:
                decoded = False
            assert ok == decoded, (m, ok)
            n_rejected += not ok
    assert n_rejected > 100
