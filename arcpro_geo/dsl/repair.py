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

:func:`repair_program_report` also says what it did: one :class:`Repair` per change, with a kind
from :data:`REPAIR_KINDS`, so that a pipeline can record that a program was changed (and how) instead
of passing a clipped or substituted program off as the model's own.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.polygon import orient

from .checks import DEFAULT_TOLERANCE, Tolerance, check_contour
from .errors import ProgramCheckError
from .grammar import EDGE_ROOFS, MAX_RISE_RATIO
from .program import ROOF_TYPES, Layer, Program, Roof
from .roofcheck import CONVEX_ONLY, extent, is_convex


#: What a repair can do to a program, kind -> meaning (docs/run.md lists them).
REPAIR_KINDS = {
    "contour_fixed": "a contour had duplicate vertices, the wrong orientation or crossed itself and was "
                     "replaced by the nearest valid polygon",
    "height_fixed": "a layer with a height <= 0 got the minimum height",
    "child_clipped": "a child sticking out of its parent was clipped to it",
    "subtree_dropped": "a layer (and its children) vanished in the repair and was dropped",
    "box_substituted": "no root layer survived: a box around the first root's vertices stands in for the program",
    "roof_fixed": "a roof was made valid for its (repaired) contour: made flat, rise clipped, edge moved, or a "
                  "hip/pyramid on a non-convex contour made a gable",
    "small_layer_dropped": "a predicted layer's contour was smaller than a building part can be (below "
                           "`MIN_LAYER_AREA_M2`) and was dropped with its children",
}

#: The smallest contour (m2) a predicted layer may have in a run's CRS: a 0.5 m square, below the
#: spacing of airborne points. A predicted sliver (seen on Delft: a triangle of 55 mm2 as a
#: building's only layer) is no part of a building, however well its tall thin walls happen to fit.
MIN_LAYER_AREA_M2 = 0.25


@dataclass(frozen=True)
class Repair:
    """One change :func:`repair_program_report` made; ``layer`` is the layer's name in the input."""

    kind: str
    layer: str | None
    detail: str

    def to_dict(self) -> dict:
        return {"kind": self.kind, "layer": self.layer, "detail": self.detail}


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
    return _repair_contour(contour, tol, clip)[0]


def _repair_contour(contour, tol: Tolerance, clip: Polygon | None):
    """(contour or None, fixed: the contour itself was invalid, clipped: it was cut to ``clip``)."""
    pts = []
    for p in contour:
        if not pts or pts[-1] != tuple(p):
            pts.append(tuple(p))
    while len(pts) > 1 and pts[0] == pts[-1]:
        pts.pop()
    fixed = len(pts) != len(contour)
    if len(pts) < 3:
        return None, True, False
    try:
        return_ok = check_contour(tuple(pts), tol)
        if clip is None or clip.buffer(tol.length, join_style="mitre").covers(return_ok):
            return tuple(pts), fixed, False
    except ProgramCheckError:
        fixed = True
    poly = _largest_polygon(shapely.make_valid(Polygon(pts)))
    if poly is None:
        return None, True, False
    if clip is not None:
        inside = _largest_polygon(poly.intersection(clip))
        clipped = inside is None or inside.area < poly.area * (1 - 1e-9)
        poly = inside
        if poly is None:
            return None, fixed, True
    else:
        clipped = False
    if poly.area < tol.area:
        return None, fixed, clipped
    return _contour_of(poly, tol), fixed, clipped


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
    out, log = repair_program_report(program, tol, min_size)
    if notes is not None:
        notes.extend(r.detail for r in log if r.kind == "roof_fixed")
    return out


def repair_program_report(program: Program, tol: Tolerance = DEFAULT_TOLERANCE,
                          min_size: float = 0.01) -> tuple[Program, tuple[Repair, ...]]:
    """:func:`repair_program` and what it changed (empty when the program was valid already)."""
    kept: dict[str, Polygon] = {}
    layers: list[Layer] = []
    log: list[Repair] = []
    dropped: set[str] = set()
    for l in program.layers:
        if l.parent is not None and l.parent not in kept:
            dropped.add(l.name)
            continue  # parent dropped: drop the subtree
        h = l.h if l.h > 0 else min_size
        if not l.h > 0:
            log.append(Repair("height_fixed", l.name, f"height {l.h:g} raised to {min_size:g}"))
        parent_poly = kept.get(l.parent) if l.parent else None
        c, fixed, clipped = _repair_contour(l.contour, tol, parent_poly)
        if fixed:
            log.append(Repair("contour_fixed", l.name, f"contour of {l.name} ({len(l.contour)} vertices) was not "
                              "a simple counter-clockwise polygon"))
        if clipped and c is not None:
            lost = 1.0 - Polygon(c).area / max(abs(Polygon(l.contour).area), tol.area)
            log.append(Repair("child_clipped", l.name, f"{l.name} clipped to its parent {l.parent} "
                              f"({max(lost, 0.0):.0%} of its area removed)"))
        if c is None:
            dropped.add(l.name)
            continue
        kept[l.name] = Polygon(c)
        roof_notes: list[str] = []
        roof = repair_roof(l, c, roof_notes)
        log.extend(Repair("roof_fixed", l.name, n) for n in roof_notes)
        layers.append(Layer(l.name, l.parent, float(h), c, roof))
    for name in sorted(dropped, key=[x.name for x in program.layers].index):
        l = program.layer(name)
        if l.parent is None or l.parent not in dropped:  # report the top of each dropped subtree once
            lost = [x.name for x in program.layers if x.name in dropped and _descends(program, x.name, name)]
            log.append(Repair("subtree_dropped", name, f"{name} vanished in the repair and was dropped"
                              + (f" with {len(lost) - 1} descendant(s)" if len(lost) > 1 else "")))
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
        roof_notes = []
        roof = None if first is None else repair_roof(first, box, roof_notes)
        log.extend(Repair("roof_fixed", first.name, n) for n in roof_notes)
        layers = [Layer("L1", None, float(h), box, roof)]
        log.append(Repair("box_substituted", first.name if first else None,
                          f"no root layer survived; a {x1 - x0:.3g} x {y1 - y0:.3g} box stands in"))
    return Program(program.ground_z, tuple(layers)).canonical_names(), tuple(log)


def drop_small_layers(program: Program, min_area: float = MIN_LAYER_AREA_M2
                      ) -> tuple[Program | None, tuple[Repair, ...]]:
    """``program`` without its layers whose contour is smaller than ``min_area`` (in the program's
    units squared), each dropped with its subtree, and one ``small_layer_dropped`` repair per dropped
    subtree; ``(None, repairs)`` when no root layer is left (nothing of the program describes a
    building)."""
    dropped: set[str] = set()
    log: list[Repair] = []
    for l in program.layers:
        if l.parent in dropped:
            dropped.add(l.name)
            continue
        area = abs(Polygon(l.contour).area) if len(l.contour) >= 3 else 0.0
        if area < min_area:
            dropped.add(l.name)
            below = [x.name for x in program.layers if _descends(program, x.name, l.name)]
            log.append(Repair("small_layer_dropped", l.name, f"{l.name}'s contour is {area:.3g}, smaller than "
                              f"{min_area:g}: dropped" + (f" with {len(below) - 1} descendant(s)" if len(below) > 1 else "")))
    if not dropped:
        return program, ()
    layers = tuple(l for l in program.layers if l.name not in dropped)
    if not any(l.parent is None for l in layers):
        return None, tuple(log)
    return Program(program.ground_z, layers).canonical_names(), tuple(log)


def _descends(program: Program, name: str, ancestor: str) -> bool:
    """Whether layer ``name`` is ``ancestor`` or one of its descendants."""
    parent = {l.name: l.parent for l in program.layers}
    while name is not None:
        if name == ancestor:
            return True
        name = parent.get(name)
    return False
