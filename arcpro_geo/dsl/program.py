"""Program types and tree utilities.

A program is ``SetGround(z)`` followed by ``CreateLayer`` statements. Each layer is a vertical prism
of height ``h`` whose bottom stands on its parent's top (on the ground for a root) and whose
cross-section is a simple, counter-clockwise polygon ``contour``. A layer may carry a ``roof``
(:class:`Roof`); none means flat. The walls always rise ``h`` above the layer's base (the eave
plane); a pitched roof adds ``rise`` above it, and children stand on the eave plane. Values are frozen and compare
exactly; coordinates are world units (metres) unless a program is explicitly normalised.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Iterator

Point2 = tuple[float, float]


ROOF_TYPES = ("flat", "shed", "gable", "hip", "pyramid")


@dataclass(frozen=True)
class Roof:
    """A roof primitive on a layer's eave plane (base + h).

    ``type`` is one of :data:`ROOF_TYPES`; ``rise`` is the height (m) of the ridge or apex above
    the eaves (> 0 for every pitched type); ``edge`` is the index k of the contour edge from vertex
    k to k+1 that orients the roof: a gable's ridge runs parallel to it, a shed's low eave lies on
    it and the roof rises away from it; hip and pyramid ignore it (it is 0 for them).
    """

    type: str
    rise: float = 0.0
    edge: int = 0

    @property
    def pitched(self) -> bool:
        return self.type != "flat"


@dataclass(frozen=True)
class Layer:
    name: str
    parent: str | None  # None: stands on the ground (Φ)
    h: float
    contour: tuple[Point2, ...]
    roof: Roof | None = None  # None: flat

    @property
    def pitched(self) -> bool:
        return self.roof is not None and self.roof.pitched

    @property
    def area(self) -> float:
        return polygon_area(self.contour)

    @property
    def perimeter(self) -> float:
        c = self.contour
        return sum(math.dist(c[i], c[(i + 1) % len(c)]) for i in range(len(c)))


@dataclass(frozen=True)
class Program:
    ground_z: float
    layers: tuple[Layer, ...]

    # --- structure ---------------------------------------------------------------------------
    def layer(self, name: str) -> Layer:
        for layer in self.layers:
            if layer.name == name:
                return layer
        raise KeyError(name)

    def children_map(self) -> dict[str | None, list[str]]:
        """Parent name (None = ground) -> names of its children, in statement order."""
        out: dict[str | None, list[str]] = {None: []}
        for layer in self.layers:
            out.setdefault(layer.name, [])
        for layer in self.layers:
            out.setdefault(layer.parent, []).append(layer.name)
        return out

    def parent_map(self) -> dict[str, str | None]:
        return {layer.name: layer.parent for layer in self.layers}

    def roots(self) -> list[Layer]:
        return [layer for layer in self.layers if layer.parent is None]

    def bfs(self) -> list[Layer]:
        """Layers in breadth-first order (roots first, siblings in statement order)."""
        by_name = {layer.name: layer for layer in self.layers}
        children = self.children_map()
        order: list[Layer] = []
        queue = deque(children[None])
        while queue:
            name = queue.popleft()
            order.append(by_name[name])
            queue.extend(children.get(name, []))
        return order

    def depth_of(self) -> dict[str, int]:
        """Layer name -> depth (1 for a root)."""
        depth: dict[str, int] = {}
        for layer in self.bfs():
            depth[layer.name] = 1 if layer.parent is None else depth[layer.parent] + 1
        return depth

    @property
    def depth(self) -> int:
        """Tree depth: 1 = only roots, 0 = no layers."""
        return max(self.depth_of().values(), default=0)

    def base_z(self) -> dict[str, float]:
        """Layer name -> world z of its bottom face."""
        base: dict[str, float] = {}
        by_name = {layer.name: layer for layer in self.layers}
        for layer in self.bfs():
            if layer.parent is None:
                base[layer.name] = self.ground_z
            else:
                parent = by_name[layer.parent]
                base[layer.name] = base[parent.name] + parent.h
        return base

    def top_z(self) -> dict[str, float]:
        base = self.base_z()
        return {layer.name: base[layer.name] + layer.h for layer in self.layers}

    @property
    def max_height(self) -> float:
        """Top of the highest layer above the ground (m)."""
        tops = self.top_z()
        return max((t - self.ground_z for t in tops.values()), default=0.0)

    @property
    def total_vertices(self) -> int:
        return sum(len(layer.contour) for layer in self.layers)

    def walk(self) -> Iterator[tuple[Layer, int]]:
        depth = self.depth_of()
        for layer in self.bfs():
            yield layer, depth[layer.name]

    # --- transforms --------------------------------------------------------------------------
    def canonical_names(self) -> "Program":
        """The same tree re-serialised breadth-first with layers named ``L1, L2, ...``."""
        order = self.bfs()
        rename = {layer.name: f"L{i + 1}" for i, layer in enumerate(order)}
        layers = tuple(
            Layer(rename[l.name], None if l.parent is None else rename[l.parent], l.h, l.contour, l.roof)
            for l in order
        )
        return Program(self.ground_z, layers)

    def map_xy(self, fn) -> "Program":
        """Apply ``fn(x, y) -> (x', y')`` to every contour vertex (orientation is preserved only
        by orientation-preserving maps)."""
        layers = tuple(
            Layer(l.name, l.parent, l.h, tuple(tuple(map(float, fn(x, y))) for x, y in l.contour), l.roof)
            for l in self.layers
        )
        return Program(self.ground_z, layers)

    def affine(self, scale: float, dx: float, dy: float, dz: float) -> "Program":
        """Uniform scale then translate: ``p' = scale * p + d`` (heights scale too)."""
        layers = tuple(
            Layer(
                l.name, l.parent, float(l.h * scale),
                tuple((float(x * scale + dx), float(y * scale + dy)) for x, y in l.contour),
                None if l.roof is None else Roof(l.roof.type, float(l.roof.rise * scale), l.roof.edge),
            )
            for l in self.layers
        )
        return Program(float(self.ground_z * scale + dz), layers)


def polygon_area(contour) -> float:
    """Signed shoelace area: positive for counter-clockwise rings."""
    n = len(contour)
    s = 0.0
    for i in range(n):
        x0, y0 = contour[i]
        x1, y1 = contour[(i + 1) % n]
        s += x0 * y1 - x1 * y0
    return 0.5 * s


def attributes(program: Program) -> dict:
    """Flat program attributes (the vocabulary the filter queries; see docs/filter.md), with the
    roof attributes of :func:`arcpro_geo.dsl.roofattrs.roof_attributes`."""
    from .roofattrs import roof_attributes

    layers = program.layers
    heights = [l.h for l in layers]
    children = program.children_map()
    roots = program.roots()
    return {
        "layers": len(layers),
        "roots": len(roots),
        "depth": program.depth,
        "ground_z": program.ground_z,
        "max_height": program.max_height,
        "footprint_area": sum(abs(l.area) for l in roots),
        "vertices": program.total_vertices,
        "heights": heights,
        "min_layer_height": min(heights, default=0.0),
        "max_layer_height": max(heights, default=0.0),
        "total_area": sum(abs(l.area) for l in layers),
        "max_children": max((len(children.get(l.name, [])) for l in layers), default=0),
        **roof_attributes(program),
    }
