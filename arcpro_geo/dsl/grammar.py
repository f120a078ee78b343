"""The one definition of the ArcPro grammar.

Everything else derives from this file: the statement keywords the text parser accepts, the token
vocabulary, the numeric fields and their bins, the limits, and the finite-state machine that masks
decoding. Nobody writes a token index by hand; look tokens up through :data:`GRAMMAR`.

Token sequence of a program (paper Table 1, plus a roof clause after each contour)::

    <BOS> <Φ> <SetGround> [z] </z>
          <L1> <CreateLayer> <Φ>  [h] </h> [x] [y] </p> [x] [y] </p> [x] [y] </p> ... <Gable> [rise] <E0>
          <L2> <CreateLayer> <L1> [h] </h> [x] [y] </p> ... <Flat>
    <EOS> <PAD> ...

The roof clause is a roof-type token; pitched types add their rise (a numeric token of the
``rise`` field), and shed and gable the edge token ``<Ek>`` (k < the contour's vertex count) that
orients them. The flat grammar (:data:`FLAT_GRAMMAR`, ``arcpro-grammar/1``) has no roof clause and
no roof tokens; the default grammar (:data:`GRAMMAR`, ``arcpro-grammar/2``) has the same tokens
with the same ids, then the roof and edge tokens after the numeric bins, so a flat model's token
ids keep their meaning in the roofed grammar.

Layers come in breadth-first order, so the parent indices of consecutive layers never decrease
(a ground parent ``Φ`` counts as 0): the grammar enforces that, which makes the serialisation of a
tree unique up to the order of siblings.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

from .program import ROOF_TYPES

GRAMMAR_VERSION = "arcpro-grammar/2"
"""Version of the default grammar (:data:`GRAMMAR`); each :class:`Grammar` carries its own."""
FLAT_GRAMMAR_VERSION = "arcpro-grammar/1"

# Statement keywords of the text form.
GROUND_NAME = "Φ"
GROUND_ASCII = "G"
SET_GROUND = "SetGround"
CREATE_LAYER = "CreateLayer"

# Limits a program file may not exceed (checked before any geometry is built).
MAX_LAYERS = 64
MAX_VERTICES_PER_CONTOUR = 256
MAX_TOTAL_VERTICES = 4096
MAX_TEXT_BYTES = 1 << 20

# Roofs. Text-form constructors and tokens of each roof type; which types an edge orients.
ROOF_CALLS = {"flat": "Flat", "shed": "Shed", "gable": "Gable", "hip": "Hip", "pyramid": "Pyramid"}
ROOF_TOKENS = {t: f"<{c}>" for t, c in ROOF_CALLS.items()}
EDGE_ROOFS = ("shed", "gable")
#: A rise above this many times the layer's larger bounding-box side (a pitch of 84..87 degrees)
#: is refused by the checks and clipped by the repair.
MAX_RISE_RATIO = 10.0


@dataclass(frozen=True)
class NumericField:
    """A numeric slot of the token sequence: the value range its bins cover."""

    name: str
    lo: float
    hi: float


@dataclass(frozen=True)
class Grammar:
    """Token vocabulary and limits of the tokenised (model) form of programs.

    ``fields`` give each numeric slot its own value range in the normalised frame, so that no bin
    is spent where values cannot be: contour coordinates and the ground lie in ``[-0.5, 0.5]``
    (the unit cube), heights and roof rises in ``(0, 1]`` (a ridge stays inside the cube). The
    paper quantises every value on ``[-1, 1]``; that grammar is :func:`paper_grammar`.
    """

    n_bins: int = 100
    max_layers: int = 16
    max_vertices: int = 16
    fields: tuple[NumericField, ...] = (
        NumericField("z", -0.5, 0.5),
        NumericField("h", 0.0, 1.0),
        NumericField("x", -0.5, 0.5),
        NumericField("y", -0.5, 0.5),
        NumericField("rise", 0.0, 1.0),
    )
    specials: tuple[str, ...] = ("<PAD>", "<BOS>", "<EOS>")
    keywords: tuple[str, ...] = ("<Φ>", "<SetGround>", "</z>", "<CreateLayer>", "</h>", "</p>")
    version: str = GRAMMAR_VERSION
    #: Roof types with a token, in token order; empty: no roof clause (the flat grammar).
    roof_types: tuple[str, ...] = ROOF_TYPES
    _names: tuple[str, ...] = field(init=False, repr=False, compare=False)
    _index: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.n_bins < 2 or self.max_layers < 1 or self.max_vertices < 3:
            raise ValueError("grammar needs n_bins >= 2, max_layers >= 1, max_vertices >= 3")
        unknown = [t for t in self.roof_types if t not in ROOF_TYPES]
        if unknown or len(set(self.roof_types)) != len(self.roof_types):
            raise ValueError(f"roof_types {self.roof_types!r}: each must be one of {ROOF_TYPES}, once")
        if self.roof_types and "flat" not in self.roof_types:
            raise ValueError("a grammar with roofs needs the 'flat' roof type (every layer has a roof clause)")
        if any(t != "flat" for t in self.roof_types) and "rise" not in {f.name for f in self.fields}:
            raise ValueError("a grammar with pitched roofs needs a 'rise' numeric field")
        names = list(self.specials) + list(self.keywords)
        names += [f"<L{i}>" for i in range(1, self.max_layers + 1)]
        names += [f"<N{k}>" for k in range(self.n_bins)]
        names += [ROOF_TOKENS[t] for t in self.roof_types]
        if self.has_edges:
            names += [f"<E{k}>" for k in range(self.max_vertices)]
        object.__setattr__(self, "_names", tuple(names))
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(names)})

    # --- vocabulary -------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    @property
    def vocab_size(self) -> int:
        return len(self._names)

    def id(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"no token {name} in grammar {self.version}") from None

    @property
    def pad(self) -> int:
        return 0

    @property
    def bos(self) -> int:
        return 1

    @property
    def eos(self) -> int:
        return 2

    @property
    def ground(self) -> int:
        return self.id("<Φ>")

    @property
    def set_ground(self) -> int:
        return self.id("<SetGround>")

    @property
    def end_z(self) -> int:
        return self.id("</z>")

    @property
    def create_layer(self) -> int:
        return self.id("<CreateLayer>")

    @property
    def end_h(self) -> int:
        return self.id("</h>")

    @property
    def end_p(self) -> int:
        return self.id("</p>")

    @property
    def layer0(self) -> int:
        """Token id of ``<L1>``; ``<Li>`` is ``layer0 + i - 1``."""
        return len(self.specials) + len(self.keywords)

    def layer_token(self, i: int) -> int:
        if not 1 <= i <= self.max_layers:
            raise ValueError(f"layer index {i} outside 1..{self.max_layers}")
        return self.layer0 + i - 1

    def label_index(self, token: int) -> int | None:
        """``k`` for the token ``<Lk>``, None for any other token."""
        k = token - self.layer0 + 1
        return k if 1 <= k <= self.max_layers else None

    @property
    def num0(self) -> int:
        """Token id of the first numeric bin ``<N0>``."""
        return self.layer0 + self.max_layers

    def is_numeric(self, token: int) -> bool:
        return self.num0 <= token < self.num0 + self.n_bins

    # --- roofs ------------------------------------------------------------------------------
    @property
    def has_roofs(self) -> bool:
        """True when every layer ends with a roof clause (grammar 2); False: all layers flat."""
        return bool(self.roof_types)

    @property
    def has_edges(self) -> bool:
        return any(t in EDGE_ROOFS for t in self.roof_types)

    @property
    def roof0(self) -> int:
        """Token id of the first roof-type token (the roof tokens follow the numeric bins)."""
        return self.num0 + self.n_bins

    def roof_token(self, roof_type: str) -> int:
        if roof_type not in self.roof_types:
            raise KeyError(f"grammar {self.version} has no {roof_type!r} roof token")
        return self.roof0 + self.roof_types.index(roof_type)

    def roof_type_of(self, token: int) -> str | None:
        """Roof type of a roof-type token, None for any other token."""
        k = token - self.roof0
        return self.roof_types[k] if 0 <= k < len(self.roof_types) else None

    @property
    def edge0(self) -> int:
        """Token id of ``<E0>``; ``<Ek>`` is ``edge0 + k`` (k < max_vertices)."""
        return self.roof0 + len(self.roof_types)

    def edge_token(self, k: int) -> int:
        if not self.has_edges or not 0 <= k < self.max_vertices:
            raise ValueError(f"edge {k} has no token in grammar {self.version}")
        return self.edge0 + k

    def edge_index(self, token: int) -> int | None:
        """``k`` for the token ``<Ek>``, None for any other token."""
        k = token - self.edge0
        return k if self.has_edges and 0 <= k < self.max_vertices else None

    # --- numeric fields ---------------------------------------------------------------------
    def numeric_field(self, name: str) -> NumericField:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    def bin_width(self, name: str) -> float:
        f = self.numeric_field(name)
        return (f.hi - f.lo) / self.n_bins

    def quantize(self, name: str, value: float) -> int:
        """Bin index of ``value`` (clamped into the field's range)."""
        f = self.numeric_field(name)
        k = int((value - f.lo) / (f.hi - f.lo) * self.n_bins)
        return min(max(k, 0), self.n_bins - 1)

    def dequantize(self, name: str, k: int) -> float:
        """Centre of bin ``k``: the value a numeric token stands for."""
        f = self.numeric_field(name)
        return f.lo + (k + 0.5) * (f.hi - f.lo) / self.n_bins

    # --- limits -----------------------------------------------------------------------------
    @property
    def max_sequence_length(self) -> int:
        """BOS + ground (4) + layers * (5 + 3 * vertices + roof clause (0 or up to 3)) + EOS."""
        roof = 3 if self.has_roofs else 0
        return 1 + 4 + self.max_layers * (5 + 3 * self.max_vertices + roof) + 1

    def describe(self) -> dict:
        d = {
            "version": self.version,
            "n_bins": self.n_bins,
            "max_layers": self.max_layers,
            "max_vertices": self.max_vertices,
            "fields": {f.name: [f.lo, f.hi] for f in self.fields},
            "vocab_size": self.vocab_size,
        }
        if self.has_roofs:
            d["roof_types"] = list(self.roof_types)
        return d

    @property
    def vocab_hash(self) -> str:
        """Hash of everything that gives a token its meaning; stored in checkpoints."""
        h = hashlib.sha256(self.version.encode())
        h.update("\x00".join(self._names).encode())
        for f in self.fields:
            h.update(f"{f.name}:{f.lo!r}:{f.hi!r}".encode())
        return h.hexdigest()[:16]


_FLAT_FIELDS = Grammar.__dataclass_fields__["fields"].default[:4]


def paper_grammar(roofs: bool = True) -> Grammar:
    """The paper's setting: every numeric value on ``[-1, 1]`` at 0.02 (100 bins); the paper has
    no roofs, ``roofs=True`` adds this project's roof clause (rises on ``[0, 1]``)."""
    fields = tuple(NumericField(n, -1.0, 1.0) for n in "zhxy")
    if not roofs:
        return Grammar(fields=fields, version=FLAT_GRAMMAR_VERSION, roof_types=())
    return Grammar(fields=fields + (NumericField("rise", 0.0, 1.0),))


GRAMMAR = Grammar()
"""The default grammar, ``arcpro-grammar/2``: layers with roofs."""

FLAT_GRAMMAR = Grammar(fields=_FLAT_FIELDS, version=FLAT_GRAMMAR_VERSION, roof_types=())
"""``arcpro-grammar/1``: flat layers only, the vocabulary of the shipped model (hash c3809c812bf07380)."""

GRAMMAR_PRESETS: dict[str, Grammar] = {"roofs": GRAMMAR, "flat": FLAT_GRAMMAR}
"""Grammars a model may be trained for, by the name a training config gives (``[model] grammar``)."""


def grammar_preset(name: str) -> Grammar:
    if name not in GRAMMAR_PRESETS:
        raise ValueError(f"unknown grammar {name!r}; known: {sorted(GRAMMAR_PRESETS)}")
    return GRAMMAR_PRESETS[name]


def preset_name(grammar: Grammar) -> str | None:
    """Name of the preset equal to ``grammar`` (same version and vocabulary hash), or None."""
    for name, g in GRAMMAR_PRESETS.items():
        if g.version == grammar.version and g.vocab_hash == grammar.vocab_hash:
            return name
    return None


def find_grammar(version: str | None, vocab_hash: str | None) -> Grammar | None:
    """The preset (or paper) grammar with this version and vocabulary hash, or None."""
    for g in (*GRAMMAR_PRESETS.values(), paper_grammar(True), paper_grammar(False)):
        if g.version == version and g.vocab_hash == vocab_hash:
            return g
    return None


def token_table(grammar: Grammar) -> list[tuple[str, str, str]]:
    """``(ids, tokens, meaning)`` rows describing the vocabulary of ``grammar`` (docs/dsl.md's
    token table is generated from it by ``scripts/dsl_tables.py``)."""
    g = grammar
    meaning = {"<PAD>": "padding after `<EOS>`", "<BOS>": "start of sequence", "<EOS>": "end of sequence",
               "<Φ>": "the ground (target of SetGround, parent of roots)", "<SetGround>": "statement keyword",
               "</z>": "ends the ground height", "<CreateLayer>": "statement keyword",
               "</h>": "ends a layer height", "</p>": "ends a contour vertex"}
    rows = [(str(g.id(n)), f"`{n}`", meaning[n]) for n in (*g.specials, *g.keywords)]

    def span(first: int, count: int, a: str, b: str, what: str) -> None:
        rows.append((f"{first}-{first + count - 1}", f"`{a}`..`{b}`", what))

    span(g.layer0, g.max_layers, "<L1>", f"<L{g.max_layers}>", f"layer labels (the model form allows {g.max_layers} layers)")
    fields = ", ".join(f"`{f.name}` on [{f.lo:g}, {f.hi:g}]" for f in g.fields)
    span(g.num0, g.n_bins, "<N0>", f"<N{g.n_bins - 1}>", f"numeric bins ({fields})")
    for t in g.roof_types:
        what = "a flat roof (the roof clause ends)" if t == "flat" else (
            f"a {t} roof: its rise follows" + (", then its edge" if t in EDGE_ROOFS else ""))
        rows.append((str(g.roof_token(t)), f"`{ROOF_TOKENS[t]}`", what))
    if g.has_edges:
        span(g.edge0, g.max_vertices, "<E0>", f"<E{g.max_vertices - 1}>",
             "the edge that orients a shed or gable (masked to the contour's vertex count)")
    return rows


def token_table_markdown(grammar: Grammar) -> str:
    lines = [f"Vocabulary of `{grammar.version}` ({grammar.vocab_size} tokens, vocab hash `{grammar.vocab_hash}`):", "",
             "| id | token | meaning |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in token_table(grammar)]
    return "\n".join(lines) + "\n"
