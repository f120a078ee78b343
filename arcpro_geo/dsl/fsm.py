"""A vectorised finite-state machine over the token grammar.

For a batch of token prefixes it gives the mask of tokens allowed next; decoding under that mask
can only produce sequences that :func:`arcpro_geo.dsl.tokens.decode` reads. The machine enforces
the statement syntax of :mod:`arcpro_geo.dsl.grammar`, sequential layer labels, parents defined
earlier in breadth-first order, 3..``max_vertices`` vertices per contour and at most
``max_layers`` layers, and in a grammar with roofs the roof clause after each contour (a roof
type, a rise for pitched types, an edge ``<Ek>`` with k below the contour's vertex count for shed
and gable). Geometry (simple polygons, nesting) cannot be a token-level rule; the
decoder repairs it (see :func:`arcpro_geo.dsl.repair.repair_program`).

State is four small integer arrays, so one step for 256 prefixes is a handful of numpy ops.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grammar import EDGE_ROOFS, GRAMMAR, Grammar

# Phases: what the next token must be. The roof phases come after those of the flat grammar, so a
# phase id means the same in both grammars (the model embeds phases).
PH_BOS, PH_GROUND, PH_SETGROUND, PH_Z, PH_END_Z, PH_LABEL, PH_CREATE, PH_PARENT, PH_H, PH_END_H, \
    PH_X, PH_Y, PH_END_P, PH_AFTER_P, PH_DONE, PH_ERROR = range(16)
N_FLAT_PHASES = 16
# After a hip/pyramid token (rise, then the layer ends), after a shed/gable token (rise, then an
# edge), the edge, and the end of a layer's roof clause (next label or EOS).
PH_RISE, PH_RISE_EDGE, PH_EDGE, PH_LAYER_END = range(16, 20)
N_PHASES = 20

#: Numeric field read in each phase that admits numbers (after </p> a number starts the next x).
FIELD_OF_PHASE = {PH_Z: "z", PH_H: "h", PH_X: "x", PH_Y: "y", PH_AFTER_P: "x", PH_RISE: "rise", PH_RISE_EDGE: "rise"}


def n_phases(grammar: Grammar) -> int:
    """Number of phases the FSM of ``grammar`` can be in (the model's phase-embedding rows)."""
    return N_PHASES if grammar.has_roofs else N_FLAT_PHASES


@dataclass
class FSMState:
    phase: np.ndarray      # (B,) int
    n_layers: np.ndarray   # (B,) layers started so far (= index of the current layer)
    last_parent: np.ndarray  # (B,) parent index of the current layer (0 = ground)
    n_vert: np.ndarray     # (B,) vertices in the current contour

    def copy(self) -> "FSMState":
        return FSMState(self.phase.copy(), self.n_layers.copy(), self.last_parent.copy(), self.n_vert.copy())

    def select(self, idx) -> "FSMState":
        return FSMState(self.phase[idx], self.n_layers[idx], self.last_parent[idx], self.n_vert[idx])

    @property
    def done(self) -> np.ndarray:
        return self.phase == PH_DONE


class GrammarFSM:
    def __init__(self, grammar: Grammar = GRAMMAR):
        g = self.g = grammar
        V = g.vocab_size
        self.V = V
        base = np.zeros((N_PHASES, V), dtype=bool)
        num = slice(g.num0, g.num0 + g.n_bins)
        base[PH_BOS, g.bos] = True
        base[PH_GROUND, g.ground] = True
        base[PH_SETGROUND, g.set_ground] = True
        base[PH_Z, num] = True
        base[PH_END_Z, g.end_z] = True
        base[PH_CREATE, g.create_layer] = True
        base[PH_H, num] = True
        base[PH_END_H, g.end_h] = True
        base[PH_X, num] = True
        base[PH_Y, num] = True
        base[PH_END_P, g.end_p] = True
        base[PH_DONE, g.pad] = True
        self.roofs = g.has_roofs
        self.roof_next = np.full(V, -1, dtype=np.int64)  # roof-type token -> next phase
        self.edge_index = np.full(V, -1, dtype=np.int64)  # <Ek> -> k
        if self.roofs:
            base[PH_RISE, num] = True
            base[PH_RISE_EDGE, num] = True
            base[PH_LAYER_END, g.eos] = True
            for t in g.roof_types:
                self.roof_next[g.roof_token(t)] = (
                    PH_LAYER_END if t == "flat" else PH_RISE_EDGE if t in EDGE_ROOFS else PH_RISE)
            if g.has_edges:
                self.edge_index[g.edge0:g.edge0 + g.max_vertices] = np.arange(g.max_vertices)
        self.edge_cols = np.arange(g.max_vertices)
        # PH_LABEL, PH_PARENT, PH_AFTER_P, PH_EDGE, PH_LAYER_END labels are filled per state in mask().
        self.base = base
        self.label_cols = np.arange(g.max_layers)  # column j <-> <L{j+1}>
        # Token -> class lookups for step().
        self.is_num = np.zeros(V, dtype=bool)
        self.is_num[num] = True
        self.label_index = np.full(V, -1, dtype=np.int64)  # <Lk> -> k
        self.label_index[g.layer0:g.layer0 + g.max_layers] = np.arange(1, g.max_layers + 1)

    # --- state ------------------------------------------------------------------------------
    def initial(self, batch: int) -> FSMState:
        z = np.zeros(batch, dtype=np.int64)
        return FSMState(z.copy(), z.copy(), z.copy(), z.copy())

    def mask(self, s: FSMState) -> np.ndarray:
        """(B, V) bool: tokens allowed after each prefix."""
        g = self.g
        m = self.base[s.phase]  # fancy indexing copies
        j = self.label_cols[None, :]
        nl = s.n_layers[:, None]
        lp = s.last_parent[:, None]
        nv = s.n_vert[:, None]
        ph = s.phase[:, None]
        closed = nv >= 3
        layer_over = (ph == PH_LAYER_END) if self.roofs else ((ph == PH_AFTER_P) & closed)
        next_label = (j == nl) & (nl < g.max_layers) & ((ph == PH_LABEL) | layer_over)
        # parent <L{j+1}>: max(lp, 1) <= j+1 <= n_layers - 1
        parent_ok = (ph == PH_PARENT) & (j + 1 >= np.maximum(lp, 1)) & (j + 1 <= nl - 1)
        m[:, g.layer0:g.layer0 + g.max_layers] = next_label | parent_ok
        phase = s.phase
        m[:, g.ground] |= (phase == PH_PARENT) & (s.last_parent == 0)
        after = phase == PH_AFTER_P
        more = after & (s.n_vert < g.max_vertices)
        m[:, g.num0:g.num0 + g.n_bins] |= more[:, None]
        if not self.roofs:
            m[:, g.eos] |= after & (s.n_vert >= 3)
            return m
        m[:, g.roof0:g.roof0 + len(g.roof_types)] = (after & (s.n_vert >= 3))[:, None]
        if g.has_edges:
            m[:, g.edge0:g.edge0 + g.max_vertices] = (phase == PH_EDGE)[:, None] & (self.edge_cols[None, :] < nv)
        return m

    def step(self, s: FSMState, tokens) -> FSMState:
        """Advance every prefix by one token; a token the mask forbids moves it to PH_ERROR."""
        g = self.g
        t = np.asarray(tokens, dtype=np.int64)
        allowed = self.mask(s)[np.arange(len(t)), t]
        ph, nl, lp, nv = s.phase, s.n_layers.copy(), s.last_parent.copy(), s.n_vert.copy()
        new = np.full_like(ph, PH_ERROR)
        simple = {PH_BOS: PH_GROUND, PH_GROUND: PH_SETGROUND, PH_SETGROUND: PH_Z, PH_Z: PH_END_Z,
                  PH_END_Z: PH_LABEL, PH_CREATE: PH_PARENT, PH_H: PH_END_H, PH_END_H: PH_X,
                  PH_X: PH_Y, PH_Y: PH_END_P, PH_DONE: PH_DONE,
                  PH_RISE: PH_LAYER_END, PH_RISE_EDGE: PH_EDGE, PH_EDGE: PH_LAYER_END}
        for a, b in simple.items():
            new[ph == a] = b
        is_label = self.label_index[t] > 0
        # label starts a layer
        start = (ph == PH_LABEL) | (((ph == PH_AFTER_P) | (ph == PH_LAYER_END)) & is_label)
        new[start] = PH_CREATE
        nl[start] += 1
        nv[start] = 0
        # parent chosen
        par = ph == PH_PARENT
        new[par] = PH_H
        lp[par] = np.where(t[par] == g.ground, 0, self.label_index[t[par]])
        # vertex closed
        endp = ph == PH_END_P
        new[endp] = PH_AFTER_P
        nv[endp] += 1
        after_num = (ph == PH_AFTER_P) & self.is_num[t]
        new[after_num] = PH_Y
        after_eos = ((ph == PH_AFTER_P) | (ph == PH_LAYER_END)) & (t == g.eos)
        new[after_eos] = PH_DONE
        roof = (ph == PH_AFTER_P) & (self.roof_next[t] >= 0)
        new[roof] = self.roof_next[t[roof]]
        new[~allowed] = PH_ERROR
        new[ph == PH_ERROR] = PH_ERROR
        return FSMState(new, nl, lp, nv)

    # --- whole sequences --------------------------------------------------------------------
    def accepts(self, tokens) -> bool:
        """True if ``tokens`` (BOS ... EOS, optional trailing PAD) is a complete sentence."""
        s = self.initial(1)
        for t in tokens:
            s = self.step(s, [t])
            if s.phase[0] == PH_ERROR:
                return False
        return bool(s.phase[0] == PH_DONE)

    def field_phases(self, tokens) -> np.ndarray:
        """Phase each token was read in (teacher forcing helpers): (T,) ints."""
        s = self.initial(1)
        out = np.empty(len(tokens), dtype=np.int64)
        for i, t in enumerate(tokens):
            out[i] = s.phase[0]
            s = self.step(s, [t])
        return out

    def random_walk(self, rng: np.random.Generator, batch: int = 1, eos_bias: float = 0.3) -> list[list[int]]:
        """Random sentences of the grammar (uniform among allowed tokens, with a pull to EOS
        and the next layer label so walks end)."""
        g = self.g
        s = self.initial(batch)
        seqs = [[] for _ in range(batch)]
        for _ in range(g.max_sequence_length + 1):
            if s.done.all():
                break
            m = self.mask(s)
            w = m.astype(float)
            w[:, g.eos] *= 1 + eos_bias * 10
            w[:, g.layer0:g.layer0 + g.max_layers] *= 1 + eos_bias * 10
            w[:, g.roof0:g.roof0 + len(g.roof_types)] *= 1 + eos_bias * 10
            w /= w.sum(axis=1, keepdims=True)
            u = rng.random((batch, 1))
            tok = (w.cumsum(axis=1) < u).sum(axis=1)
            tok = np.minimum(tok, self.V - 1)
            for b in range(batch):
                if not s.done[b]:
                    seqs[b].append(int(tok[b]))
            s = self.step(s, tok)
        return seqs
