"""The one definition of the ArcPro grammar.

Everything else derives from this file: the statement keywords the text parser accepts, the token
vocabulary, the numeric fields and their bins, the limits, and the finite-state machine that masks
decoding. Nobody writes a token index by hand; look tokens up through :data:`GRAMMAR`.

Token sequence of a program (paper Table 1)::

    <BOS> <Φ> <SetGround> [z] </z>
          <L1> <CreateLayer> <Φ>  [h] </h> [x] [y] </p> [x] [y] </p> [x] [y] </p> ...
          <L2> <CreateLayer> <L1> [h] </h> [x] [y] </p> ...
    <EOS> <PAD> ...

Layers come in breadth-first order, so the parent indices of consecutive layers never decrease
(a ground parent ``Φ`` counts as 0): the grammar enforces that, which makes the serialisation of a
tree unique up to the order of siblings.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

GRAMMAR_VERSION = "arcpro-grammar/1"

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
    (the unit cube), heights in ``(0, 1]``. The paper quantises every value on ``[-1, 1]``; that
    grammar is :func:`paper_grammar`.
    """

    n_bins: int = 100
    max_layers: int = 16
    max_vertices: int = 16
    fields: tuple[NumericField, ...] = (
        NumericField("z", -0.5, 0.5),
        NumericField("h", 0.0, 1.0),
        NumericField("x", -0.5, 0.5),
        NumericField("y", -0.5, 0.5),
    )
    specials: tuple[str, ...] = ("<PAD>", "<BOS>", "<EOS>")
    keywords: tuple[str, ...] = ("<Φ>", "<SetGround>", "</z>", "<CreateLayer>", "</h>", "</p>")
    _names: tuple[str, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.n_bins < 2 or self.max_layers < 1 or self.max_vertices < 3:
            raise ValueError("grammar needs n_bins >= 2, max_layers >= 1, max_vertices >= 3")
        names = list(self.specials) + list(self.keywords)
        names += [f"<L{i}>" for i in range(1, self.max_layers + 1)]
        names += [f"<N{k}>" for k in range(self.n_bins)]
        object.__setattr__(self, "_names", tuple(names))

    # --- vocabulary -------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    @property
    def vocab_size(self) -> int:
        return len(self._names)

    def id(self, name: str) -> int:
        return self._names.index(name)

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
        """BOS + ground (4) + layers * (5 + 3 * vertices) + EOS."""
        return 1 + 4 + self.max_layers * (5 + 3 * self.max_vertices) + 1

    def describe(self) -> dict:
        return {
            "version": GRAMMAR_VERSION,
            "n_bins": self.n_bins,
            "max_layers": self.max_layers,
            "max_vertices": self.max_vertices,
            "fields": {f.name: [f.lo, f.hi] for f in self.fields},
            "vocab_size": self.vocab_size,
        }

    @property
    def vocab_hash(self) -> str:
        """Hash of everything that gives a token its meaning; stored in checkpoints."""
        h = hashlib.sha256(GRAMMAR_VERSION.encode())
        h.update("\x00".join(self._names).encode())
        for f in self.fields:
            h.update(f"{f.name}:{f.lo!r}:{f.hi!r}".encode())
        return h.hexdigest()[:16]


def paper_grammar() -> Grammar:
    """The paper's setting: every numeric value on ``[-1, 1]`` at 0.02 (100 bins)."""
    return Grammar(fields=tuple(NumericField(n, -1.0, 1.0) for n in "zhxy"))


GRAMMAR = Grammar()
