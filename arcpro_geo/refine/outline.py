"""Outlines a program can use: a polygon's exterior as a simple CCW ring within the grammar's limit."""
from __future__ import annotations

import numpy as np
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from arcpro_geo.dsl import GRAMMAR


def simplify_outline(poly, max_vertices: int = GRAMMAR.max_vertices) -> tuple[tuple[float, float], ...] | None:
    """The polygon's exterior (holes dropped: the DSL has none; of a multipolygon, the largest
    part) as a CCW ring of at most ``max_vertices`` vertices, simplified with the smallest
    Douglas-Peucker tolerance that fits; the minimum rotated rectangle as the last resort."""
    if poly is None or poly.is_empty:
        return None
    parts = [g for g in getattr(poly, "geoms", [poly]) if g.geom_type == "Polygon" and g.area > 0]
    if not parts:
        return None
    shell = Polygon(max(parts, key=lambda g: g.area).exterior)
    scale = max(np.sqrt(shell.area), 1e-6)
    for tol in [0.0, *(scale * f for f in (0.002, 0.005, 0.01, 0.02, 0.04, 0.08, 0.15))]:
        s = shell.simplify(tol, preserve_topology=True) if tol else shell.normalize()
        s = orient(s, 1.0)
        ring = list(s.exterior.coords)[:-1]
        if 3 <= len(ring) <= max_vertices and s.is_valid and s.area > 0:
            return tuple((float(x), float(y)) for x, y in ring)
    rect = orient(shell.minimum_rotated_rectangle, 1.0)
    return tuple((float(x), float(y)) for x, y in list(rect.exterior.coords)[:-1])
