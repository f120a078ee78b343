"""Which roofs a layer's contour can carry: the one rule that the checks, the repair, the readers
and the compiler share.

* the type is one of :data:`~arcpro_geo.dsl.program.ROOF_TYPES`;
* a flat roof has neither rise nor edge;
* a pitched roof has a finite rise ``0 < rise <= MAX_RISE_RATIO * extent`` (extent: the larger
  side of the contour's bounding box; beyond that it is a spike, not a roof);
* shed and gable name an edge of the contour (``0 <= edge < vertices``); hip and pyramid take
  none (edge 0);
* hip and pyramid need a convex contour: their construction, equal-slope planes from every edge,
  is not a hip roof at a reflex corner, so such programs are refused rather than compiled into a
  wrong solid.
"""
from __future__ import annotations

import math

from .grammar import EDGE_ROOFS, MAX_RISE_RATIO
from .program import ROOF_TYPES, Roof

#: Roof types that need a convex contour.
CONVEX_ONLY = ("hip", "pyramid")


def is_convex(contour) -> bool:
    """Whether a counter-clockwise ring turns left (or goes straight) at every vertex."""
    n = len(contour)
    for i in range(n):
        (x0, y0), (x1, y1), (x2, y2) = contour[i - 1], contour[i], contour[(i + 1) % n]
        ax, ay, bx, by = x1 - x0, y1 - y0, x2 - x1, y2 - y1
        if ax * by - ay * bx < -1e-12 * math.hypot(ax, ay) * math.hypot(bx, by):
            return False
    return True


def extent(contour) -> float:
    """The larger side of the contour's axis-aligned bounding box."""
    xs = [p[0] for p in contour]
    ys = [p[1] for p in contour]
    return max(max(xs) - min(xs), max(ys) - min(ys))


def roof_problem(contour, roof: Roof | None) -> str | None:
    """Why ``roof`` cannot stand on ``contour``; None when it can (or the layer is flat)."""
    if roof is None:
        return None
    t, rise, edge = roof.type, roof.rise, roof.edge
    if t not in ROOF_TYPES:
        return f"unknown roof type {t!r}; known: {', '.join(ROOF_TYPES)}"
    if isinstance(rise, bool) or not isinstance(rise, (int, float)) or not math.isfinite(rise):
        return f"rise must be a finite number, got {rise!r}"
    if isinstance(edge, bool) or not isinstance(edge, int):
        return f"edge must be an integer vertex index, got {edge!r}"
    if t == "flat":
        if rise != 0 or edge != 0:
            return f"a flat roof has no rise or edge (got rise={rise!r}, edge={edge!r})"
        return None
    if rise <= 0:
        return f"a {t} roof needs a positive rise, got {rise!r}"
    e = extent(contour)
    if rise > MAX_RISE_RATIO * e:
        return f"rise {rise!r} is more than {MAX_RISE_RATIO:g} times the layer's extent ({e:.6g}); not a roof"
    n = len(contour)
    if t in EDGE_ROOFS:
        if not 0 <= edge < n:
            return f"edge {edge} is out of range: the contour has {n} edges (0..{n - 1})"
    elif edge != 0:
        return f"a {t} roof takes no edge (got edge={edge})"
    if t in CONVEX_ONLY and not is_convex(contour):
        return f"a {t} roof needs a convex contour (this one has a reflex corner); use gable or shed"
    return None
