"""Cleaning at the two ends of the compiler: programs before the union, triangles after it.

Programs (:func:`simplify_contour`, :func:`clean_program`): decoded and snapped programs carry
features far below anything the model predicts or a city file can hold: two contour vertices a
fraction of a millimetre apart, a vertex a hair off the straight line between its neighbours,
a notch thinner than the output grid. Exact booleans keep them, and once the vertices are rounded
to the millimetres of a CityJSON file they become repeated points, rings that cross themselves
and faces that are not planar. Every vertex whose removal moves the contour by less than the
feature length is therefore dropped before the union.

Triangles (:func:`remove_degenerate`): when a child's vertex lies on its parent's wall up to float
rounding (1e-15 m), the boolean union keeps a sliver of that width; snapping the vertices to the
program's exact coordinates turns it into zero-area triangles: needles (an edge of zero length)
and caps (a vertex on the opposite edge). Needles are removed by collapsing their short edge, caps
by flipping their long edge towards the neighbouring triangle, which leaves the surface unchanged
(the cap has no area) and the mesh closed. Both are the standard mesh-cleaning moves of robust
boolean kernels.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from shapely.geometry import Point, Polygon

from arcpro_geo.dsl import Program, ProgramError, Tolerance, check_contour

from .errors import CompileError

#: The smallest feature a compiled building keeps, as a multiple of the check tolerance
#: (``Tolerance.length``, 1e-4 of the program's extent): 1e-3 of the extent, a tenth of one
#: coordinate bin of the grammar, 1 cm for a 10 m building.
FEATURE_FACTOR = 10.0


def feature_length(tol: Tolerance) -> float:
    """Contour features shorter than this are dropped before the union (see the module doc)."""
    return FEATURE_FACTOR * tol.length


def _thinness(a, p, b) -> float:
    """Height of the triangle ``a p b`` over its longest side: how far the contour moves, at most,
    when ``p`` is dropped from ``... a p b ...``."""
    sides = (math.dist(a, p), math.dist(p, b), math.dist(b, a))
    cross = (p[0] - a[0]) * (b[1] - a[1]) - (p[1] - a[1]) * (b[0] - a[0])
    return abs(cross) / max(max(sides), 1e-300)


def simplify_contour(contour, length: float) -> tuple:
    """``contour`` without the vertices whose triangle with their two neighbours is thinner than
    ``length``: near-duplicate vertices, vertices a hair off a straight edge, the tips of zero-width
    spikes and the corners of hair-thin notches, the thinnest first; at least three vertices stay.
    Every remaining vertex keeps its exact coordinates."""
    pts = [tuple(p) for p in contour]
    while len(pts) > 3:
        n = len(pts)
        thin = [_thinness(pts[i - 1], pts[i], pts[(i + 1) % n]) for i in range(n)]
        k = int(np.argmin(thin))
        if thin[k] >= length:
            break
        del pts[k]
    return tuple(pts)


def _closest(p, a, b) -> tuple[float, float]:
    """(distance from ``p`` to segment ``ab``, position along it in 0..1)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    d2 = dx * dx + dy * dy
    t = 0.0 if d2 == 0 else min(max(((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / d2, 0.0), 1.0)
    return math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy), t


def adopt_parent_corners(program: Program, length: float, tol: Tolerance) -> Program:
    """``program`` with every vertex of a layer's parent or of its siblings (roots are siblings)
    that lies within ``length`` of the layer's edge (not at its ends) inserted into that edge.

    A child's edge that runs along its parent's wall for a stretch and then cuts across a notch of
    the parent leaves, where the two nearly coincide, a roof sliver a fraction of a millimetre wide:
    a face ring that runs out and back along the same line (val3dity 104). Two abutting roots (a
    footprint split into parts) whose shared wall is split at different points on either side
    meet only up to float rounding, and the union keeps a slot of zero width between them. With
    the other layer's corners in the contour, shared stretches have the same end points and
    coincide exactly. Nothing moves by more than ``length``; a layer whose contour would become
    invalid keeps its own.
    """
    by_name = {l.name: l for l in program.layers}
    kids = program.children_map()
    out = {}
    roofs = {}
    for layer in program.layers:
        c = list(layer.contour)
        roofs[layer.name] = layer.roof
        if layer.pitched and layer.roof.type not in ("shed", "gable"):
            out[layer.name] = tuple(c)  # hip/pyramid planes come from every edge: no collinear corners
            continue
        donors = [] if layer.parent is None else list(by_name[layer.parent].contour)
        donors += [p for n in kids.get(layer.parent, []) if n != layer.name for p in by_name[n].contour]
        for v in donors:
            if v in c:
                continue
            n = len(c)
            hits = [(d, i) for i in range(n) for d, t in [_closest(v, c[i], c[(i + 1) % n])]
                    if d < length and 0.0 < t < 1.0 and math.dist(v, c[i]) >= length
                    and math.dist(v, c[(i + 1) % n]) >= length]
            if hits:
                c.insert(min(hits)[1] + 1, tuple(v))
        if len(c) != len(layer.contour):
            try:
                check_contour(c, tol)
            except ProgramError:
                c = list(layer.contour)
        if layer.pitched and len(c) != len(layer.contour):
            # the roof's edge k keeps naming the same wall: the new index of its start vertex
            roofs[layer.name] = dataclasses.replace(layer.roof, edge=c.index(tuple(layer.contour[layer.roof.edge])))
        out[layer.name] = tuple(c)
    return Program(program.ground_z, tuple(dataclasses.replace(l, contour=out[l.name], roof=roofs[l.name])
                                           for l in program.layers))


def _inward(c: list, k: int, length: float, poly: Polygon):
    """Vertex ``k`` of ring ``c`` moved by ``length`` into the polygon along its corner's bisector,
    or None when neither way along the bisector lies inside."""
    q, a, b = c[k], c[k - 1], c[(k + 1) % len(c)]
    ua = (a[0] - q[0], a[1] - q[1])
    ub = (b[0] - q[0], b[1] - q[1])
    la, lb = math.hypot(*ua), math.hypot(*ub)
    d = (ua[0] / la + ub[0] / lb, ua[1] / la + ub[1] / lb)
    n = math.hypot(*d)
    if n < 1e-12:  # a straight vertex: move along the inward normal
        d, n = (-ua[1] / la, ua[0] / la), 1.0
    for sign in (1.0, -1.0):
        p = (q[0] + sign * length * d[0] / n, q[1] + sign * length * d[1] / n)
        if poly.contains(Point(p)):
            return p
    return None


def separate_touching_siblings(program: Program, length: float, tol: Tolerance) -> Program:
    """``program`` with siblings (children of one layer) that touch only at single points moved apart
    there by ``length``: the corner of the later sibling at the touching point steps into its own
    interior.

    Two prisms that meet at one corner meet along a vertical edge, where their union is not a
    2-manifold (a shell touching itself: val3dity 306). Roots are built as separate parts instead
    (:mod:`.parts`); siblings stand on the same parent, so they are parted by a gap of ``length``.
    Where a third sibling also reaches the point, the siblings together fill around it and nothing
    moves. A layer whose moved contour would be invalid keeps its own.
    """
    out = {l.name: list(l.contour) for l in program.layers}
    kids = program.children_map()
    for parent, names in kids.items():
        if parent is None or len(names) < 2:
            continue
        for i, na in enumerate(names):
            for nb in names[i + 1:]:
                pa, pb = Polygon(out[na]), Polygon(out[nb])
                common = pa.intersection(pb)
                if common.is_empty or common.area > tol.area or common.length > tol.length:
                    continue
                others = [Polygon(out[n]) for n in names if n not in (na, nb)]
                c = list(out[nb])
                for k, q in enumerate(c):
                    if pa.distance(Point(q)) > tol.length:
                        continue
                    # a third sibling at the point fills around it: the union is a 2-manifold there
                    if any(o.distance(Point(q)) <= tol.length for o in others):
                        continue
                    near = [c[k - 1], c[(k + 1) % len(c)]]
                    near += [((q[0] + r[0]) / 2, (q[1] + r[1]) / 2) for r in near[:2]]
                    if any(pa.distance(Point(r)) <= tol.length for r in near):
                        continue  # a wall shared from the point on (up to rounding): no corner contact
                    moved = _inward(c, k, length, pb)
                    if moved is not None:
                        c[k] = moved
                try:
                    poly = check_contour(c, tol)
                except ProgramError:
                    continue
                if Polygon(out[parent]).buffer(tol.length, join_style="mitre").covers(poly) and pa.distance(poly) > 0:
                    out[nb] = c
    return Program(program.ground_z, tuple(dataclasses.replace(l, contour=tuple(out[l.name])) for l in program.layers))


def clean_program(program: Program, length: float, tol: Tolerance) -> Program:
    """``program`` with every contour simplified by :func:`simplify_contour`; a layer keeps its
    contour where the simplified one would be invalid or stick out of its (simplified) parent by
    more than ``length`` (welding, which follows, moves vertices by at most that much)."""
    done: dict[str, tuple] = {}
    for layer in program.bfs():
        c = simplify_contour(layer.contour, length)
        if c != tuple(layer.contour):
            try:
                poly = check_contour(c, tol)
            except ProgramError:
                c = tuple(layer.contour)
            else:
                if layer.parent is not None and not Polygon(done[layer.parent]).buffer(
                        length, join_style="mitre").covers(poly):
                    c = tuple(layer.contour)
        done[layer.name] = c
    return Program(program.ground_z, tuple(dataclasses.replace(l, contour=done[l.name], roof=_kept_roof(l, done[l.name]))
                                           for l in program.layers))


def _kept_roof(layer, contour: tuple):
    """The layer's roof on its simplified ``contour``: a shed's or gable's edge k names the wall
    from vertex k, so its index follows that vertex; where the vertex itself was dropped (it lay
    within the feature length of the line through its neighbours) the wall it started is now part
    of the edge from the previous kept vertex."""
    roof = layer.roof
    if roof is None or tuple(contour) == tuple(layer.contour):
        return roof
    if roof.type not in ("shed", "gable"):
        return dataclasses.replace(roof, edge=0) if roof.edge >= len(contour) else roof
    old = [tuple(p) for p in layer.contour]
    kept = {p: i for i, p in enumerate(contour)}
    n = len(old)
    for back in range(n):  # the roof's start vertex, else the nearest kept one before it
        v = old[(roof.edge - back) % n]
        if v in kept:
            return dataclasses.replace(roof, edge=kept[v])
    return dataclasses.replace(roof, edge=0)


def _edges_of(t):
    a, b, c = t
    return ((a, b), (b, c), (c, a))


class _Mesh:
    def __init__(self, vertices: np.ndarray, faces: np.ndarray, tri_layer: np.ndarray):
        self.v = vertices
        self.faces = [tuple(f) for f in faces.tolist()]
        self.layer = tri_layer.tolist()
        self.alive = [True] * len(self.faces)
        self.owner = {}
        for t, f in enumerate(self.faces):
            for e in _edges_of(f):
                self.owner[e] = t

    def set(self, t: int, f: tuple[int, int, int], layer: int) -> None:
        for e in _edges_of(self.faces[t]):
            if self.owner.get(e) == t:
                del self.owner[e]
        self.faces[t], self.layer[t] = f, layer
        for e in _edges_of(f):
            self.owner[e] = t

    def kill(self, t: int) -> None:
        for e in _edges_of(self.faces[t]):
            if self.owner.get(e) == t:
                del self.owner[e]
        self.alive[t] = False


def _shape(v: np.ndarray, f) -> tuple[float, float, int]:
    """(shortest edge, height over the longest edge, index of the longest edge) of a triangle."""
    p = v[list(f)]
    edges = [p[1] - p[0], p[2] - p[1], p[0] - p[2]]
    lengths = [float(np.linalg.norm(e)) for e in edges]
    k = int(np.argmax(lengths))
    area2 = float(np.linalg.norm(np.cross(edges[0], -edges[2])))
    return min(lengths), area2 / max(lengths[k], 1e-300), k


def _heights(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Height of every triangle over its longest edge (vectorised :func:`_shape`)."""
    p = v[faces]
    e = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]], axis=1)
    longest = np.linalg.norm(e, axis=2).max(axis=1)
    area2 = np.linalg.norm(np.cross(e[:, 0], -e[:, 2]), axis=1)
    return area2 / np.maximum(longest, 1e-300)


def remove_degenerate(vertices: np.ndarray, faces: np.ndarray, tri_layer: np.ndarray, eps: float):
    """Faces and layer ids with every triangle thinner than ``eps`` removed (vertices unchanged)."""
    height = _heights(vertices, faces)
    if len(height) == 0 or height.min() > eps:
        return faces, tri_layer
    m = _Mesh(vertices, faces, tri_layer)
    budget = 20 * len(m.faces) + 100
    work = [t for t in range(len(m.faces)) if height[t] <= eps]
    while work:
        budget -= 1
        if budget < 0:
            raise CompileError("degenerate_surface", "zero-area triangles could not be removed")
        t = work.pop()
        if not m.alive[t]:
            continue
        s, h, k = _shape(vertices, m.faces[t])
        if h > eps:
            continue
        if s <= eps:
            work.extend(_collapse(m, t))
        else:
            work.extend(_flip(m, t, k))
    keep = [t for t in range(len(m.faces)) if m.alive[t]]
    return np.asarray([m.faces[t] for t in keep], dtype=np.int64), np.asarray([m.layer[t] for t in keep], dtype=np.int32)


def _flip(m: _Mesh, t: int, k: int) -> list[int]:
    f = m.faces[t]
    a, b, c = f[k], f[(k + 1) % 3], f[(k + 2) % 3]  # edge a->b is the long one, c lies on it
    o = m.owner.get((b, a))
    if o is None or not m.alive[o]:
        raise CompileError("not_watertight", "a sliver triangle has no neighbour across its long edge")
    g = m.faces[o]
    d = next(x for x in g if x not in (a, b))
    if (c, d) in m.owner or (d, c) in m.owner:
        raise CompileError("degenerate_surface", "a sliver cannot be flipped away (edge exists)")
    layer = m.layer[o]
    m.set(t, (a, d, c), layer)
    m.set(o, (d, b, c), layer)
    return [t, o]


def _collapse(m: _Mesh, t: int) -> list[int]:
    f = m.faces[t]
    lengths = [np.linalg.norm(m.v[f[(i + 1) % 3]] - m.v[f[i]]) for i in range(3)]
    i = int(np.argmin(lengths))
    p, q = f[i], f[(i + 1) % 3]  # merge q into p (they are within eps; p's coordinates win)
    touched = []
    o = m.owner.get((q, p))
    ring_p = {x for u, g in enumerate(m.faces) if m.alive[u] and p in g for x in g} - {p}
    ring_q = {x for u, g in enumerate(m.faces) if m.alive[u] and q in g for x in g} - {q}
    opposite = {x for x in f if x not in (p, q)} | ({x for x in m.faces[o] if x not in (p, q)} if o is not None else set())
    if (ring_p & ring_q) - opposite:  # link condition: collapsing would pinch the surface
        raise CompileError("degenerate_surface", "a zero-length edge cannot be collapsed")
    m.kill(t)
    if o is not None and m.alive[o]:
        m.kill(o)
    for u, f2 in enumerate(m.faces):
        if m.alive[u] and q in f2:
            m.set(u, tuple(p if x == q else x for x in f2), m.layer[u])
            touched.append(u)
    return touched


def drop_flat_shells(vertices: np.ndarray, faces: np.ndarray, tri_layer: np.ndarray, eps: float):
    """Faces and layer ids without the closed shells that enclose no volume (``|volume| <= eps``).

    Where sibling walls coincide up to float rounding, the union can leave a fin: the same
    triangles twice, facing both ways, connected to nothing else. Closed and consistently wound,
    it passes every topological check, but it is no solid (val3dity 301, too few polygons)."""
    n = len(vertices)
    parent = np.arange(n)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b, c in faces.tolist():
        ra, rb, rc = find(a), find(b), find(c)
        parent[rb] = ra
        parent[find(rc)] = ra
    shell = np.array([find(a) for a in faces[:, 0].tolist()])
    p = (vertices - vertices.min(axis=0))[faces]  # local: no cancellation at CRS coordinates
    six_vol = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2]))
    keep = np.ones(len(faces), dtype=bool)
    for root in np.unique(shell):
        members = shell == root
        if abs(six_vol[members].sum()) / 6.0 <= eps:
            keep &= ~members
    return faces[keep], tri_layer[keep]
