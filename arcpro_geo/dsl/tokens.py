"""Tokenisation: the unit-cube normalisation and the program <-> token sequence bijection.

The building is normalised into the unit cube ``[-0.5, 0.5]^3`` from the point cloud's range (a
centre, one scale and optionally a rotation about z into the cloud's minimum-area-rectangle frame);
the :class:`Normalization` travels with the program so it can be undone. Numeric values are then
quantised into the grammar's bins. On quantised programs, ``decode(encode(p)) == p`` and
``encode(decode(t)) == t``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ProgramSyntaxError
from .grammar import EDGE_ROOFS, GRAMMAR, Grammar
from .program import Layer, Program, Roof


def _scaled_roof(roof: Roof | None, factor: float) -> Roof | None:
    return None if roof is None else Roof(roof.type, float(roof.rise * factor), roof.edge)


@dataclass(frozen=True)
class Normalization:
    """``unit = R(-angle) @ (world - center) / scale`` (rotation about z through ``center``)."""

    center: tuple[float, float, float]
    scale: float
    angle: float = 0.0

    @classmethod
    def from_points(cls, points: np.ndarray, canonical_frame: bool = False,
                    ground_z: float | None = None) -> "Normalization":
        """The frame of the points' box; with ``ground_z`` the box reaches down (or up) to that
        known ground height, so a roof-only airborne cloud's ground lies inside the unit cube."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"expected an (N, 3) point array with N > 0, got shape {pts.shape}")
        if not np.isfinite(pts).all():
            raise ValueError("point cloud contains NaN or infinite coordinates")
        angle = canonical_angle(pts[:, :2]) if canonical_frame else 0.0
        c, s = math.cos(-angle), math.sin(-angle)
        xy = pts[:, :2] @ np.array([[c, s], [-s, c]])  # rotate by -angle
        rot = np.column_stack([xy, pts[:, 2]])
        lo, hi = rot.min(axis=0), rot.max(axis=0)
        if ground_z is not None and np.isfinite(ground_z):
            lo[2], hi[2] = min(lo[2], float(ground_z)), max(hi[2], float(ground_z))
        mid_rot = (lo + hi) / 2
        scale = float(max((hi - lo).max(), 1e-9))
        # centre in world coordinates: rotate the rotated-frame midpoint back by +angle
        c2, s2 = math.cos(angle), math.sin(angle)
        cx = mid_rot[0] * c2 - mid_rot[1] * s2
        cy = mid_rot[0] * s2 + mid_rot[1] * c2
        return cls((float(cx), float(cy), float(mid_rot[2])), scale, float(angle))

    def _rot(self, sign: float) -> np.ndarray:
        a = sign * self.angle
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s], [s, c]])

    def points_to_unit(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64) - np.asarray(self.center)
        xy = p[:, :2] @ self._rot(-1.0).T
        return (np.column_stack([xy, p[:, 2]]) / self.scale).astype(np.float32)

    def points_from_unit(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64) * self.scale
        xy = p[:, :2] @ self._rot(1.0).T
        return np.column_stack([xy, p[:, 2]]) + np.asarray(self.center)

    def program_to_unit(self, program: Program) -> Program:
        cx, cy, cz = self.center
        R = self._rot(-1.0)
        inv = 1.0 / self.scale

        def f(x, y):
            v = R @ np.array([x - cx, y - cy])
            return v[0] * inv, v[1] * inv

        p = program.map_xy(f)
        return Program(
            float((program.ground_z - cz) * inv),
            tuple(Layer(l.name, l.parent, float(l.h * inv), l.contour, _scaled_roof(l.roof, inv)) for l in p.layers),
        )

    def program_from_unit(self, program: Program) -> Program:
        cx, cy, cz = self.center
        R = self._rot(1.0)
        s = self.scale

        def f(x, y):
            v = R @ np.array([x * s, y * s])
            return v[0] + cx, v[1] + cy

        p = program.map_xy(f)
        return Program(
            float(program.ground_z * s + cz),
            tuple(Layer(l.name, l.parent, float(l.h * s), l.contour, _scaled_roof(l.roof, s)) for l in p.layers),
        )

    def to_json(self) -> dict:
        return {"center": list(self.center), "scale": self.scale, "angle": self.angle}

    @classmethod
    def from_json(cls, d: dict) -> "Normalization":
        return cls(tuple(float(v) for v in d["center"]), float(d["scale"]), float(d.get("angle", 0.0)))


def canonical_angle(xy: np.ndarray) -> float:
    """Angle in [-pi/4, pi/4) of the minimum-area bounding rectangle of ``xy`` points."""
    from scipy.spatial import ConvexHull, QhullError

    pts = np.unique(np.round(np.asarray(xy, dtype=np.float64), 9), axis=0)
    if len(pts) < 3:
        return 0.0
    try:
        hull = pts[ConvexHull(pts).vertices]
    except QhullError:
        return 0.0
    edges = np.roll(hull, -1, axis=0) - hull
    angles = np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2)
    best, best_area = 0.0, math.inf
    for a in np.unique(np.round(angles, 9)):
        c, s = math.cos(-a), math.sin(-a)
        r = hull @ np.array([[c, s], [-s, c]])
        area = np.prod(r.max(axis=0) - r.min(axis=0))
        if area < best_area - 1e-12:
            best, best_area = float(a), area
    if best >= math.pi / 4:
        best -= math.pi / 2
    return best


def canonicalize(program: Program) -> Program:
    """The unique serialisation used as a training target: breadth-first, siblings ordered by
    their contour's lowest (y, x) vertex, each contour starting at its lowest (y, x) vertex (a
    roof's edge index follows its edge), flat roofs as None, layers renamed ``L1..Ln``."""
    children = program.children_map()
    by_name = {l.name: l for l in program.layers}

    def key(name):
        c = by_name[name].contour
        return min((y, x) for x, y in c)

    ordered_children = {p: sorted(ch, key=key) for p, ch in children.items()}
    order: list[str] = []
    queue = list(ordered_children[None])
    while queue:
        n = queue.pop(0)
        order.append(n)
        queue.extend(ordered_children.get(n, []))
    rename = {n: f"L{i + 1}" for i, n in enumerate(order)}
    layers = []
    for n in order:
        l = by_name[n]
        c = list(l.contour)
        k = min(range(len(c)), key=lambda i: (c[i][1], c[i][0]))
        roof = l.roof
        if roof is not None and roof.type == "flat" and roof.rise == 0:
            roof = None
        elif roof is not None and roof.type in EDGE_ROOFS:
            roof = Roof(roof.type, roof.rise, (roof.edge - k) % len(c))
        layers.append(Layer(rename[n], None if l.parent is None else rename[l.parent], l.h, tuple(c[k:] + c[:k]), roof))
    return Program(program.ground_z, tuple(layers))


def encode(program: Program, grammar: Grammar = GRAMMAR) -> list[int]:
    """Token ids of a program in the normalised frame (BOS ... EOS, no padding).

    The program must be in breadth-first order with at most ``grammar.max_layers`` layers of at
    most ``grammar.max_vertices`` vertices (use :func:`canonicalize` first)."""
    g = grammar
    if len(program.layers) > g.max_layers:
        raise ProgramSyntaxError(f"{len(program.layers)} layers exceed the token limit {g.max_layers}")
    index = {l.name: i + 1 for i, l in enumerate(program.layers)}
    n = lambda field, v: g.num0 + g.quantize(field, v)
    toks = [g.bos, g.ground, g.set_ground, n("z", program.ground_z), g.end_z]
    last_parent = 0
    for i, l in enumerate(program.layers, start=1):
        if not 3 <= len(l.contour) <= g.max_vertices:
            raise ProgramSyntaxError(f"layer {l.name}: {len(l.contour)} vertices, tokens allow 3..{g.max_vertices}")
        pi = 0 if l.parent is None else index.get(l.parent, 10**9)
        if pi >= i or pi < last_parent:
            raise ProgramSyntaxError(f"layer {l.name}: not in breadth-first order (use canonicalize)")
        last_parent = pi
        toks += [g.layer_token(i), g.create_layer, g.ground if pi == 0 else g.layer_token(pi), n("h", l.h), g.end_h]
        for x, y in l.contour:
            toks += [n("x", x), n("y", y), g.end_p]
        toks += _encode_roof(l, g)
    toks.append(g.eos)
    return toks


def _encode_roof(l: Layer, g: Grammar) -> list[int]:
    """The roof clause of a layer (none in a grammar without roofs, where the layer must be flat)."""
    roof = l.roof
    kind = "flat" if roof is None else roof.type
    if not g.has_roofs:
        if kind != "flat":
            raise ProgramSyntaxError(f"layer {l.name} has a {kind} roof; grammar {g.version} has no roof tokens")
        return []
    if kind not in g.roof_types:
        raise ProgramSyntaxError(f"layer {l.name}: roof type {kind!r} has no token in grammar {g.version}")
    out = [g.roof_token(kind)]
    if kind == "flat":
        return out
    out.append(g.num0 + g.quantize("rise", roof.rise))
    if kind in EDGE_ROOFS:
        if not 0 <= roof.edge < len(l.contour):
            raise ProgramSyntaxError(f"layer {l.name}: roof edge {roof.edge} outside 0..{len(l.contour) - 1}")
        out.append(g.edge_token(roof.edge))
    return out


def decode(tokens, grammar: Grammar = GRAMMAR) -> Program:
    """Program (normalised frame, bin centres) of a token sequence the grammar accepts.

    A direct recursive-descent reading of the same rules the FSM masks with (tests check that
    both accept exactly the same sequences); any other sequence raises
    :class:`ProgramSyntaxError` naming the token position. The result is syntactically a
    program; geometric validity is :func:`repair_program`'s job."""
    g = grammar
    toks = [int(t) for t in tokens]
    while toks and toks[-1] == g.pad:
        toks.pop()
    pos = 0

    def fail(what: str):
        if pos >= len(toks):
            raise ProgramSyntaxError(f"sequence ends where {what} was expected", f"token {pos}")
        t = toks[pos]
        name = g.names[t] if 0 <= t < g.vocab_size else str(t)
        raise ProgramSyntaxError(f"token {name} not allowed here; expected {what}", f"token {pos}")

    def take(tok_id: int, what: str) -> None:
        nonlocal pos
        if pos >= len(toks) or toks[pos] != tok_id:
            fail(what)
        pos += 1

    def number(field: str) -> float:
        nonlocal pos
        if pos >= len(toks) or not g.is_numeric(toks[pos]):
            fail(f"a number ({field})")
        pos += 1
        return g.dequantize(field, toks[pos - 1] - g.num0)

    take(g.bos, "<BOS>")
    take(g.ground, "<Φ>")
    take(g.set_ground, "<SetGround>")
    ground = number("z")
    take(g.end_z, "</z>")
    layers: list[Layer] = []
    last_parent = 0
    while True:
        i = len(layers) + 1
        if layers and pos < len(toks) and toks[pos] == g.eos:
            pos += 1
            break
        if i > g.max_layers:
            fail("<EOS> (layer limit reached)")
        take(g.layer_token(i), f"<L{i}>" + (" or <EOS>" if layers else ""))
        take(g.create_layer, "<CreateLayer>")
        t = toks[pos] if pos < len(toks) else -1
        k = g.label_index(t)
        if t == g.ground and last_parent == 0:
            parent, last_parent = None, 0
        elif k is not None and max(last_parent, 1) <= k <= i - 1:
            parent, last_parent = f"L{k}", k
        else:
            fail(f"a parent defined before L{i} in breadth-first order")
        pos += 1
        h = number("h")
        take(g.end_h, "</h>")
        pts = []
        while True:
            x = number("x")
            y = number("y")
            take(g.end_p, "</p>")
            pts.append((x, y))
            if len(pts) >= g.max_vertices or pos >= len(toks) or not g.is_numeric(toks[pos]):
                break
        if len(pts) < 3:
            fail("another vertex (a contour needs 3)")
        roof = None
        if g.has_roofs:
            kind = g.roof_type_of(toks[pos]) if pos < len(toks) else None
            if kind is None:
                fail("a roof type" + ("" if len(pts) >= g.max_vertices else " or another vertex"))
            pos += 1
            if kind != "flat":
                rise = number("rise")
                edge = 0
                if kind in EDGE_ROOFS:
                    e = g.edge_index(toks[pos]) if pos < len(toks) else None
                    if e is None or e >= len(pts):
                        fail(f"a roof edge <E0>..<E{len(pts) - 1}>")
                    edge = e
                    pos += 1
                roof = Roof(kind, rise, edge)
        layers.append(Layer(f"L{i}", parent, h, tuple(pts), roof))
    if pos != len(toks):
        fail("nothing after <EOS>")
    return Program(ground, tuple(layers))


def quantize_program(program: Program, grammar: Grammar = GRAMMAR) -> Program:
    """The program the tokens can represent: every value moved to its bin centre."""
    return decode(encode(program, grammar), grammar)
