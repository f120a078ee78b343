"""Architectural trees: six modes that cover the building structures a city holds.

=================  =====  ============================================================================
mode               ratio  tree
=================  =====  ============================================================================
``single``         0.20   one layer (a flat-roofed block on any footprint)
``stacked``        0.20   a chain of 2-4 layers, each a setback of the one below (M = 1 contraction)
``podium_tower``   0.15   a low podium (1-3 storeys) with one taller tower (contraction or a cell
                          union), the tower sometimes with its own setback
``podium_towers``  0.15   a podium with 2-4 sibling towers (M > 1 bisection), some with a setback
``multi_branch``   0.15   the paper's iterative growth: a leaf (depth < 3) is picked at random and
                          spawns M = 1..3 children, 2-5 times (depth up to 3, several children)
``multi_root``     0.15   2-3 roots side by side (annexes touching or overlapping the main
                          block's facades), each root sometimes with one child
=================  =====  ============================================================================

Heights are whole storeys (``storey_height_m`` each, jittered by up to 5 %), the number of
storeys skewed towards low buildings, the highest roof within ``total_height_m`` of the ground;
the ground z is uniform in ``ground_z_m``. A step that fails the validator is retried
``max_attempts`` times and then falls back to fewer children, so synthesis always terminates; a
mode whose minimum structure (or feature floor, see :func:`representable`) cannot be met is
retried with a new root, and the label finally reports what was built (``single`` for a lone
layer).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import Polygon

from ..dsl.program import Layer, Program, Roof
from ..dsl.tokens import canonicalize
from .config import DEFAULT_CONFIG, SynthConfig
from .contours import cell_children, clean_ring, clearance, contract_child, edge_lengths, pick, valid_contour
from .footprints import root_footprint
from .roofs import dormers, draw_roof

_HEIGHT_SKEW = 1.5  # exponent on a uniform draw: storeys and height limits favour low buildings
_MIN_INSET_FRAC = 0.03  # smallest setback, of the root's size: keeps children off the parent's bins


@dataclass
class _Node:
    contour: np.ndarray
    h: float
    parent: int | None
    depth: int
    feature_m: float = 0.0  # the min_feature its contour was validated against
    children: list[int] = field(default_factory=list)
    roof: Roof | None = None
    annex: bool = False  # a multi_root annex (shed roofs are common there)


class _Tree:
    """Mutable builder; :meth:`program` freezes it into a canonical :class:`Program`."""

    def __init__(self, cfg, rng, ground_z: float, size: float, levels: int):
        self.cfg, self.rng, self.ground_z = cfg, rng, ground_z
        self.nodes: list[_Node] = []
        lo, hi = cfg.total_height_m
        # highest roof above ground for this sample: room for ``levels`` stacked layers
        lo = min(max(lo, levels * cfg.storey_height_m[1] * 1.1), hi)
        self.top_limit = lo + (hi - lo) * rng.random() ** _HEIGHT_SKEW
        # features must survive quantisation in the unit cube, whose scale is at most this extent
        self.min_feature = 1.05 * cfg.min_feature_frac * max(size, self.top_limit)
        self.min_inset = max(_MIN_INSET_FRAC * size, self.min_feature)

    # --- heights -----------------------------------------------------------------------------
    def storeys(self, lo: int, hi: int) -> float:
        """A height of ``lo..hi`` storeys, skewed towards the low end as in real cities
        (P(n) falls off like u^1.5 of a uniform u)."""
        cfg, rng = self.cfg, self.rng
        n = min(lo + int((hi - lo + 1) * rng.random() ** _HEIGHT_SKEW), hi)
        return float(n * rng.uniform(*cfg.storey_height_m) * rng.uniform(0.95, 1.05))

    def top_of(self, i: int | None) -> float:
        """Height above ground of the roof of node ``i`` (0 for the ground, ``None``)."""
        z = 0.0
        while i is not None:
            z += self.nodes[i].h
            i = self.nodes[i].parent
        return z

    def root_h(self, lo: int, hi: int) -> float:
        return self.fit_height(None, self.storeys(lo, hi)) or float(self.top_limit)

    def fit_height(self, parent: int | None, h: float) -> float | None:
        """Clip ``h`` so the roof stays within the sample's height limit; None if no room."""
        room = self.top_limit - self.top_of(parent)
        lo = self.cfg.storey_height_m[0] * 0.9
        if room < lo:
            return None
        return float(min(h, room))

    # --- structure ---------------------------------------------------------------------------
    def room(self) -> int:
        return self.cfg.max_layers - len(self.nodes)

    def add(self, contour: np.ndarray, h: float, parent: int | None, feature_m: float = 0.0) -> int:
        depth = 1 if parent is None else self.nodes[parent].depth + 1
        self.nodes.append(_Node(contour, h, parent, depth, feature_m))
        k = len(self.nodes) - 1
        if parent is not None:
            self.nodes[parent].children.append(k)
        return k

    def spawn(self, parent: int, m: int, storeys: tuple[int, int], single: str = "mixed") -> list[int]:
        """Add ``m`` children to ``parent`` (fewer if the validator keeps failing).

        ``single`` chooses how an M = 1 child is made: "contract", "cells" or "mixed" (70/30).
        """
        cfg, rng = self.cfg, self.rng
        m = min(m, self.room())
        if m <= 0:
            return []
        node = self.nodes[parent]
        contours = None
        while m >= 1 and contours is None:
            for _ in range(cfg.max_attempts):
                if m == 1:
                    use_contract = single == "contract" or (single == "mixed" and rng.random() < 0.7)
                    if use_contract:
                        c = contract_child(node.contour, rng, cfg, self.min_inset, self.min_feature)
                        contours = None if c is None else [c]
                    else:
                        contours = cell_children(node.contour, 1, rng, cfg, min_feature=self.min_feature)
                else:
                    contours = cell_children(node.contour, m, rng, cfg, min_feature=self.min_feature)
                if contours is not None:
                    break
            if contours is None:
                m -= 1
        out = []
        for c in contours or []:
            h = self.fit_height(parent, self.storeys(*storeys))
            if h is not None:
                out.append(self.add(c, h, parent, self.min_feature))
        return out

    def program(self) -> Program:
        layers = []
        for i, n in enumerate(self.nodes):
            contour = tuple((round(float(x), 4), round(float(y), 4)) for x, y in n.contour)
            parent = None if n.parent is None else f"L{n.parent + 1}"
            layers.append(Layer(f"L{i + 1}", parent, round(float(n.h), 4), contour, n.roof))
        return canonicalize(Program(round(float(self.ground_z), 4), tuple(layers)))


# --- the six modes ----------------------------------------------------------------------------------
def _single(t: _Tree, root: np.ndarray) -> bool:
    t.add(root, t.root_h(1, 15), None)
    return True


def _stacked(t: _Tree, root: np.ndarray) -> bool:
    k = t.add(root, t.root_h(2, 8), None)
    for _ in range(int(t.rng.integers(1, 4))):
        kids = t.spawn(k, 1, (1, 6), single="contract")
        if not kids:
            break
        k = kids[0]
    return len(t.nodes) >= 2


def _podium_tower(t: _Tree, root: np.ndarray) -> bool:
    podium = t.add(root, t.root_h(1, 3), None)
    kids = t.spawn(podium, 1, (3, 15))
    if kids and t.rng.random() < 0.3:
        t.spawn(kids[0], 1, (1, 5), single="contract")
    return len(t.nodes) >= 2


def _podium_towers(t: _Tree, root: np.ndarray) -> bool:
    podium = t.add(root, t.root_h(1, 3), None)
    kids = t.spawn(podium, int(t.rng.integers(2, 5)), (2, 12))
    for k in kids:
        if t.rng.random() < 0.25:
            t.spawn(k, 1, (1, 4), single="contract")
    return len(kids) >= 2


def _multi_branch(t: _Tree, root: np.ndarray) -> bool:
    rng = t.rng
    t.add(root, t.root_h(1, 6), None)
    for _ in range(int(rng.integers(2, 6))):
        leaves = [i for i, n in enumerate(t.nodes) if not n.children and n.depth < 3]
        if not leaves or t.room() <= 0:
            break
        leaf = leaves[int(rng.integers(len(leaves)))]
        t.spawn(leaf, 1 + pick(rng, (0.4, 0.4, 0.2)), (1, 6))
    return len(t.nodes) >= 3


def _annex(rng, main: np.ndarray, size: float) -> tuple[np.ndarray, float] | None:
    """A rectangle standing against a random facade of ``main``: flush (touching) or overlapping
    it by up to 30 % of its depth; returns it and the area it may share with ``main``."""
    n = len(main)
    i = int(rng.integers(n))
    a, b = main[i], main[(i + 1) % n]
    L = float(np.linalg.norm(b - a))
    if L < 0.15 * size:
        return None
    d = (b - a) / L
    out = np.array([d[1], -d[0]])  # right of a CCW edge = outside
    w = rng.uniform(0.3, 0.9) * L
    s = rng.uniform(0.0, L - w)
    depth = rng.uniform(0.25, 0.8) * min(L, size)
    overlap = 0.0 if rng.random() < 0.5 else rng.uniform(0.05, 0.3) * depth
    p0 = a + s * d - overlap * out
    return np.array([p0, p0 + w * d, p0 + w * d + depth * out, p0 + depth * out]), overlap * w


def _multi_root(t: _Tree, root: np.ndarray) -> bool:
    rng, cfg = t.rng, t.cfg
    size = float((root.max(axis=0) - root.min(axis=0)).max())
    t.add(root, t.root_h(1, 10), None)
    polys = [Polygon(root)]
    want = int(rng.integers(1, 3))
    for _ in range(cfg.max_attempts):
        if len(polys) > want or t.room() <= 0:
            break
        made = _annex(rng, root, size)
        if made is None:
            continue
        c, shared = clean_ring(made[0]), made[1]
        if not valid_contour(c, cfg):
            continue
        pc = Polygon(c)
        if pc.intersection(polys[0]).area > shared + 1e-6 * pc.area or any(pc.intersection(p).area > 1e-9 * pc.area for p in polys[1:]):
            continue  # the annex runs into the main block elsewhere, or into another annex
        t.nodes[t.add(c, t.root_h(1, 6), None)].annex = True
        polys.append(pc)
    roots = [i for i, n in enumerate(t.nodes) if n.parent is None]
    for r in roots:
        if rng.random() < 0.4:
            t.spawn(r, 1, (1, 6))
    return len(roots) >= 2


_LEVELS = {"single": 1, "stacked": 2, "podium_tower": 2, "podium_towers": 2, "multi_branch": 3, "multi_root": 1}
_MODES = {
    "single": _single,
    "stacked": _stacked,
    "podium_tower": _podium_tower,
    "podium_towers": _podium_towers,
    "multi_branch": _multi_branch,
    "multi_root": _multi_root,
}


def representable(tree: _Tree, frac: float) -> bool:
    """Whether every feature survives the unit-cube quantisation: edges and contour clearances of
    at least ``frac`` of the building's extent (its bounding box's largest side, what the
    normalisation divides by), and every child vertex either on its parent's boundary or at
    least that far inside it. With the default 0.02 (two bins of the default grammar), a
    quantised target keeps its shape instead of collapsing edges or crossing its parent."""
    if frac <= 0:
        return True
    xy = np.concatenate([n.contour for n in tree.nodes])
    top = max(tree.top_of(i) for i in range(len(tree.nodes)))
    limit = frac * max(float((xy.max(axis=0) - xy.min(axis=0)).max()), top)
    for n in tree.nodes:
        checked = n.feature_m >= limit  # children were validated against the floor already
        if not checked and (edge_lengths(n.contour).min() < limit or clearance(n.contour) < limit):
            return False
        if n.parent is not None:
            d = shapely.distance(shapely.linearrings(tree.nodes[n.parent].contour), shapely.points(n.contour))
            if ((d > 1e-6 * limit) & (d < limit)).any():
                return False
    return True


def add_roofs(tree: _Tree) -> None:
    """Roofs on the leaves and dormers on some of them (see :mod:`.roofs`); parents stay flat."""
    cfg, rng = tree.cfg, tree.rng
    for i in range(len(tree.nodes)):
        n = tree.nodes[i]
        if n.children:
            continue
        area = float(Polygon(n.contour).area)
        eave = tree.top_of(i)
        if n.annex:
            weights = cfg.roof_annex_weights
        elif area <= cfg.roof_small_area_m2 and eave <= cfg.roof_small_height_m:
            weights = cfg.roof_small_weights
        else:
            weights = cfg.roof_large_weights
        n.roof = draw_roof(rng, cfg, n.contour, weights, cfg.total_height_m[1] - eave)
        if n.roof is None or weights is not cfg.roof_small_weights:
            continue
        if rng.random() >= cfg.dormer_prob:
            continue
        for ring, h, roof in dormers(rng, cfg, n.contour, n.roof, tree.min_feature):
            if tree.room() <= 0:
                break
            k = tree.add(ring, h, i, tree.min_feature)
            tree.nodes[k].roof = roof


def _finish(tree: _Tree) -> Program:
    if tree.cfg.pitched_roofs:
        add_roofs(tree)
    return tree.program()


def synth_program(rng: np.random.Generator, cfg: SynthConfig = DEFAULT_CONFIG) -> tuple[Program, str]:
    """A random valid program (world metres, canonical BFS order) and the mode that built it.

    A tree that misses its mode's minimum structure, or has features below
    ``cfg.min_feature_frac`` of its extent, is rebuilt on a new root (at most four times; then the
    last structurally complete tree, or finally whatever was built, is returned)."""
    names = [k for k, _ in cfg.mode_weights]
    p = np.array([w for _, w in cfg.mode_weights], float)
    mode = names[pick(rng, p)]
    ground_z = rng.uniform(*cfg.ground_z_m)
    tree = complete = None
    for _ in range(max(2, cfg.max_attempts // 3)):
        root, _kind = root_footprint(rng, cfg)
        size = float((root.max(axis=0) - root.min(axis=0)).max())
        tree = _Tree(cfg, rng, ground_z, size, _LEVELS[mode])
        if _MODES[mode](tree, root):
            if representable(tree, cfg.min_feature_frac):
                return _finish(tree), mode
            complete = tree
    if complete is not None:
        return _finish(complete), mode
    built = _finish(tree)
    return built, ("single" if len(built.layers) == 1 else mode)


def mode_names() -> tuple[str, ...]:
    return tuple(_MODES)
