"""Make any syntactically complete program geometrically valid.

Decoding under the grammar mask guarantees syntax; geometry (simple counter-clockwise contours,
children inside parents) is restored here, deterministically, so that every sequence the grammar
accepts yields a program that passes :func:`check_program`:

* consecutive duplicate vertices are dropped, clockwise contours reversed;
* a self-intersecting contour becomes the largest polygon of its valid repair (shapely
  ``make_valid``), holes dropped;
* a child is clipped to its parent (largest piece); a child that vanishes is dropped with its
  subtree;
* if no root survives, the first root's vertices' bounding box (padded to ``min_size``) stands in.
"""
from __future__ import annotations

import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.polygon import orient

from .checks import DEFAULT_TOLERANCE, Tolerance, check_contour
from .errors import ProgramCheckError
from .program import Layer, Program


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


def repair_program(program: Program, tol: Tolerance = DEFAULT_TOLERANCE, min_size: float = 0.01) -> Program:
    """A program that passes :func:`check_program`, as close to ``program`` as the rules allow."""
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
        layers.append(Layer(l.name, l.parent, float(h), c))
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
        layers = [Layer("L1", None, float(h), ((x0, y0), (x1, y0), (x1, y1), (x0, y1)))]
    return Program(program.ground_z, tuple(layers)).canonical_names()
