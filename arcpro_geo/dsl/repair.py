"""Make any syntactically complete program geometrically valid.

Decoding under the grammar mask guarantees syntax; geometry (simple counter-clockwise contours,
children inside parents) is restored here, deterministically, so that every sequence the grammar
accepts yields a program that passes :func:`check_program`:

* consecutive duplicate vertices are dropped, clockwise contours reversed;
* a self-intersecting contour becomes the largest polygon of its valid repair (shapely
  ``make_valid``), holes dropped;
* a child is clipped to its parent (largest piece); a child that vanishes is dropped with its
  subtree;
* if no root survives, the first root's vertices' bounding box (padded to ``min_size``) stands in;
* roofs stay valid: an unknown type, a rise that is not positive and finite, or a flat roof with a
  rise becomes flat; a rise above ``MAX_RISE_RATIO`` times the layer's extent is clipped to it; a
  shed/gable edge that no longer exists (or whose contour changed) moves to the new contour's edge
  closest to the old one in direction and position; hip and pyramid edges become 0, and a hip or
  pyramid on a contour that is not convex becomes a gable of the same rise along its longest edge.

Pass a list as ``notes`` to hear what was changed, one line per change.
"""
from __future__ import annotations

import math

import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.polygon import orient

from .checks import DEFAULT_TOLERANCE, Tolerance, check_contour
from .errors import ProgramCheckError
from .grammar import EDGE_ROOFS, MAX_RISE_RATIO
from .program import ROOF_TYPES, Layer, Program, Roof
from .roofcheck import CONVEX_ONLY, extent, is_convex


def _largest_polygon(geom) -> Polygon | None:
    if geom is None or geom.is_empty:
        return None
    if isinstance(geom, Polygon):
        polys = [geom]
    elif isinstance(geom, MultiPolygon):
        polys = list(geom.geoms)
    elif hasattr(geom, "geoms"):
        polys = [g for g in geom.geoms if isinstance(g, Polygon)]
        polys += [p for g in geom.geoms if isinstance(g, MultiPolygon) for p in g.geoms]
    else:
        return None
    polys = [p for p in polys if p.area > 0]
    if not polys:
        return None
    return Polygon(max(polys, key=lambda p: p.area).exterior)


def _contour_of(poly: Polygon, tol: Tolerance) -> tuple[tuple[float, float], ...] | None:
    poly = orient(shapely.simplify(poly, 0.0), sign=1.0)
    coords = list(poly.exterior.coords)[:-1]
    out: list[tuple[float, float]] = []
    for x, y in coords:
        p = (float(x), float(y))
        if not out or abs(out[-1][0] - p[0]) + abs(out[-1][1] - p[1]) > tol.length * 1e-2:
            out.append(p)
    while len(out) > 1 and abs(out[0][0] - out[-1][0]) + abs(out[0][1] - out[-1][1]) <= tol.length * 1e-2:
        out.pop()
    if len(out) < 3:
        return None
    try:
        check_contour(tuple(out), tol)
    except ProgramCheckError:
        return None
    return tuple(out)


def repair_contour(contour, tol: Tolerance = DEFAULT_TOLERANCE, clip: Polygon | None = None):
    """A valid counter-clockwise contour close to ``contour`` (clipped to ``clip``), or None."""
    pts = []
    for p in contour:
        if not pts or pts[-1] != tuple(p):
            pts.append(tuple(p))
    while len(pts) > 1 and pts[0] == pts[-1]:
        pts.pop()
    if len(pts) < 3:
        return None
    try:
        return_ok = check_contour(tuple(pts), tol)
        if clip is None or clip.buffer(tol.length, join_style="mitre").covers(return_ok):
            return tuple(pts)
    except ProgramCheckError:
        pass
    poly = _largest_polygon(shapely.make_valid(Polygon(pts)))
    if poly is None:
        return None
    if clip is not None:
        poly = _largest_polygon(poly.intersection(clip))
        if poly is None:
            return None
    if poly.area < tol.area:
        return None
    return _contour_of(poly, tol)


def _closest_edge(old, k: int, new) -> int:
    """Index of the edge of contour ``new`` nearest to edge ``k`` of ``old``: most parallel (same
    sense), then nearest midpoint."""
    (ax, ay), (bx, by) = old[k], old[(k + 1) % len(old)]
    d0 = math.hypot(bx - ax, by - ay) or 1.0
    u0, m0 = ((bx - ax) / d0, (by - ay) / d0), ((ax + bx) / 2, (ay + by) / 2)
    xs, ys = [p[0] for p in new], [p[1] for p in new]
    scale = max(max(xs) - min(xs), max(ys) - min(ys), 1e-12)
    best, best_score = 0, math.inf
    for i in range(len(new)):
        (cx, cy), (dx, dy) = new[i], new[(i + 1) % len(new)]
        d = math.hypot(dx - cx, dy - cy) or 1.0
        cos = ((dx - cx) * u0[0] + (dy - cy) * u0[1]) / d
        dist = math.dist(((cx + dx) / 2, (cy + dy) / 2), m0) / scale
        score = (1.0 - cos) + dist
        if score < best_score - 1e-12:
            best, best_score = i, score
    return best


def repair_roof(layer: Layer, contour, notes: list | None = None) -> Roof | None:
    """A roof valid for ``contour`` (the layer's repaired contour), as close to the layer's as the
    rules allow (see the module docstring); changes are appended to ``notes``."""
    roof = layer.roof
    if roof is None:
        return None
    say = (lambda msg: notes.append(f"{layer.name}: {msg}")) if notes is not None else (lambda msg: None)
    rise = roof.rise
    if roof.type not in ROOF_TYPES:
        say(f"unknown roof type {roof.type!r} made flat")
        return None
    if roof.type == "flat":
        if rise != 0 or roof.edge != 0:
            say("flat roof's rise and edge dropped")
        return None
    if isinstance(rise, bool) or not isinstance(rise, (int, float)) or not math.isfinite(rise) or rise <= 0:
        say(f"{roof.type} roof with rise {rise!r} made flat")
        return None
    limit = MAX_RISE_RATIO * extent(contour)
    if rise > limit:
        say(f"{roof.type} roof rise {rise!r} clipped to {limit:.6g} ({MAX_RISE_RATIO:g} times the layer's extent)")
        rise = limit
    edge = roof.edge
    if roof.type in CONVEX_ONLY and not is_convex(contour):
        n = len(contour)
        longest = max(range(n), key=lambda i: (math.dist(contour[i], contour[(i + 1) % n]), -i))
        say(f"{roof.type} roof on a non-convex contour made a gable along edge {longest}")
        return Roof("gable", float(rise), longest)
    if roof.type not in EDGE_ROOFS:
        if edge != 0:
            say(f"{roof.type} roof takes no edge; edge {edge} dropped")
        edge = 0
    elif tuple(map(tuple, contour)) != tuple(map(tuple, layer.contour)) or not 0 <= edge < len(contour):
        if isinstance(edge, int) and not isinstance(edge, bool) and 0 <= edge < len(layer.contour):
            new = _closest_edge(layer.contour, edge, contour)
        else:
            new = 0
        if new != edge:
            say(f"{roof.type} roof edge {edge} moved to {new} (contour repaired to {len(contour)} vertices)")
        edge = new
    return Roof(roof.type, float(rise), int(edge))


def repair_program(program: Program, tol: Tolerance = DEFAULT_TOLERANCE, min_size: float = 0.01,
                   notes: list | None = None) -> Program:
    """A program that passes :func:`check_program`, as close to ``program`` as the rules allow.
    ``notes`` (a list), when given, receives one line per change to a roof."""
    kept: dict[str, Polygon] = {}
    layers: list[Layer] = []
    for l in program.layers:
        if l.parent is not None and l.parent not in kept:
            continue  # parent dropped: drop the subtree
        h = l.h if l.h > 0 else min_size
        c = repair_contour(l.contour, tol, kept.get(l.parent) if l.parent else None)
        if c is None:
            continue
        kept[l.name] = Polygon(c)
        layers.append(Layer(l.name, l.parent, float(h), c, repair_roof(l, c, notes)))
    if not any(l.parent is None for l in layers):
        first = next((l for l in program.layers if l.parent is None), None)
        pts = list(first.contour) if first else [(0.0, 0.0)]
        xs = [p[0] for p in pts]
        ys = [p[1] for p in pts]
        x0, x1 = min(xs), max(xs)
        y0, y1 = min(ys), max(ys)
        if x1 - x0 < min_size:
            x0, x1 = (x0 + x1) / 2 - min_size / 2, (x0 + x1) / 2 + min_size / 2
        if y1 - y0 < min_size:
            y0, y1 = (y0 + y1) / 2 - min_size / 2, (y0 + y1) / 2 + min_size / 2
        h = first.h if first and first.h > 0 else min_size
        box = ((x0, y0), (x1, y0), (x1, y1), (x0, y1))
        layers = [Layer("L1", None, float(h), box, None if first is None else repair_roof(first, box, notes))]
    return Program(program.ground_z, tuple(layers)).canonical_names()
