"""Coplanar face merging: raw union triangles -> minimal polygonal surfaces -> final triangles.

Triangles are clustered by plane (same normal and offset, connected through shared edges). A vertex
is kept only where at least three clusters meet: a vertex touched by two clusters lies on their
straight intersection line, so dropping it from both faces keeps the mesh watertight without
T-junctions. Each cluster's boundary loops, with dropped vertices removed, become one
:class:`Surface` (outer ring = largest projected area, the rest holes), which earcut re-triangulates
in the plane's 2D projection. The result has the fewest faces the solid allows.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arcpro_geo.dsl.rings import next_rows, prev_rows

from .build import RawMesh
from .errors import CompileError
from .types import GROUND, ROOF, WALL, Surface

_NORMAL_TOL = 1e-9  # 1 - cos(angle) below which two unit normals count as equal
_PLANE_TOL_REL = 1e-8  # plane offset tolerance relative to the program's scale


@dataclass(frozen=True)
class MergedMesh:
    vertices: np.ndarray  # (V, 3) float64, only vertices where >= 3 surfaces meet
    faces: np.ndarray  # (F, 3) int64
    face_kind: np.ndarray  # (F,) uint8
    face_layer: np.ndarray  # (F,) int32
    face_surface: np.ndarray  # (F,) int32
    surfaces: tuple[Surface, ...]


class _UnionFind:
    def __init__(self, n: int):
        self.parent = np.arange(n)

    def find(self, a: int) -> int:
        p = self.parent
        root = a
        while p[root] != root:
            root = p[root]
        while p[a] != root:
            p[a], a = root, p[a]
        return root

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def _edge_pairs(faces: np.ndarray) -> np.ndarray:
    """(E, 2) pairs of triangles sharing an undirected edge (each edge of a manifold has two)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    tri = np.tile(np.arange(len(faces)), 3)
    key = np.sort(e, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, tri = key[order], tri[order]
    same = np.all(key[1:] == key[:-1], axis=1)
    return np.stack([tri[:-1][same], tri[1:][same]], axis=1)


def cluster_planes(raw: RawMesh) -> tuple[np.ndarray, np.ndarray]:
    """Cluster id per triangle and unit normal per cluster."""
    v, f = raw.vertices, raw.faces
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    norm = np.linalg.norm(cross, axis=1)
    degenerate = norm <= 1e-14 * raw.scale_m**2
    n = np.where(degenerate[:, None], 0.0, cross / np.where(norm > 0, norm, 1.0)[:, None])
    offset = np.einsum("ij,ij->i", n, v[f[:, 0]])
    plane_tol = _PLANE_TOL_REL * raw.scale_m

    def on_plane(t_plane: int, t_pts: int) -> bool:
        d = v[f[t_pts]] @ n[t_plane] - offset[t_plane]
        return bool(np.all(np.abs(d) <= plane_tol))

    uf = _UnionFind(len(f))
    pairs = _edge_pairs(f)
    deg_pairs = []
    for a, b in pairs.tolist():
        if degenerate[a] or degenerate[b]:
            deg_pairs.append((a, b))
        elif n[a] @ n[b] >= 1.0 - _NORMAL_TOL and on_plane(a, b):
            uf.union(a, b)
    # A degenerate (zero-area) triangle has no normal: attach it to one neighbour whose plane holds
    # it, never to two (that could weld a wall to a roof through a sliver).
    attached = ~degenerate
    changed = True
    while changed and not attached.all():
        changed = False
        for a, b in deg_pairs:
            for d, o in ((a, b), (b, a)):
                if not attached[d] and attached[o] and not degenerate[o] and on_plane(o, d):
                    uf.union(d, o)
                    attached[d] = changed = True
                elif not attached[d] and attached[o] and degenerate[o]:
                    uf.union(d, o)
                    attached[d] = changed = True
    if not attached.all():
        raise CompileError("degenerate_surface", f"{int((~attached).sum())} zero-area triangles lie on no face")
    roots = np.array([uf.find(i) for i in range(len(f))])
    _, cluster = np.unique(roots, return_inverse=True)
    weights = np.zeros((cluster.max() + 1, 3))
    np.add.at(weights, cluster, cross)
    normals = weights / np.linalg.norm(weights, axis=1, keepdims=True)
    return cluster.astype(np.int64), normals


def _projection(normal: np.ndarray) -> tuple[int, int]:
    """Two coordinate axes onto which the plane projects with outward-CCW rings staying CCW."""
    axis = int(np.argmax(np.abs(normal)))
    i, j = {0: (1, 2), 1: (2, 0), 2: (0, 1)}[axis]
    return (i, j) if normal[axis] > 0 else (j, i)


def _ring_area(p2: np.ndarray) -> float:
    x, y = p2[:, 0], p2[:, 1]
    return 0.5 * float(np.dot(x, next_rows(y)) - np.dot(next_rows(x), y))


def _boundary_loops(tris: np.ndarray, p2_of) -> list[list[int]]:
    """Closed loops of the edges used once (in one direction) by ``tris``.

    At a pinch vertex (the face touches itself at a corner) the next edge is the first one met
    turning clockwise from the way back, which keeps each loop simple.
    """
    directed = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    present = set(map(tuple, directed.tolist()))
    outgoing: dict[int, list[int]] = {}
    for a, b in directed.tolist():
        if (b, a) not in present:
            outgoing.setdefault(a, []).append(b)
    loops = []
    while outgoing:
        # start where the boundary does not pinch, so the first edge is unambiguous
        start = next((a for a, o in outgoing.items() if len(o) == 1), next(iter(outgoing)))
        loop, prev, cur = [start], None, start
        while True:
            options = outgoing[cur]
            if len(options) == 1 or prev is None:
                nxt = options[0]
            else:
                back = p2_of(prev) - p2_of(cur)
                a_back = np.arctan2(back[1], back[0])

                def cw(w: int) -> float:
                    d = p2_of(w) - p2_of(cur)
                    ang = (a_back - np.arctan2(d[1], d[0])) % (2 * np.pi)
                    return ang if ang > 0 else 2 * np.pi

                nxt = min(options, key=cw)
            options.remove(nxt)
            if not options:
                del outgoing[cur]
            prev, cur = cur, nxt
            if cur == start:
                break
            if cur not in outgoing or len(loop) > len(directed):
                raise CompileError("degenerate_surface", "a face boundary does not close")
            loop.append(cur)
        loops.append(loop)
    return loops


def _simple_rings(ring: list[int]) -> list[list[int]]:
    """``ring`` cut into rings that visit no vertex twice.

    Where a hole touches the outer boundary at one vertex (a child standing with one corner on its
    parent's edge), the face's boundary walk passes that vertex twice. A ring through the same
    point twice is a self-intersecting ring (ISO 19107, val3dity 104); the same boundary as an
    outer ring plus a hole that touches it at one point is a valid polygon.
    """
    out, stack = [], [list(ring)]
    while stack:
        r = stack.pop()
        seen: dict[int, int] = {}
        for pos, k in enumerate(r):
            if k in seen:
                a = seen[k]
                stack += [r[a:pos], r[:a] + r[pos:]]
                break
            seen[k] = pos
        else:
            out.append(r)
    return out


def _corner_vertices(pairs: np.ndarray, normals: np.ndarray, n_vertices: int) -> np.ndarray:
    """Vertices to keep: those touching >= 3 surfaces, and those touching exactly 2 surfaces that
    are (anti)parallel, where no well-defined intersection line exists to drop them onto (a thin
    fin or slot between near-coincident walls)."""
    touch = np.bincount(pairs[:, 0], minlength=n_vertices)
    keep = touch >= 3
    two = np.flatnonzero(touch == 2)
    if len(two):
        first = np.searchsorted(pairs[:, 0], two)
        a, b = pairs[first, 1], pairs[first + 1, 1]
        parallel = np.abs(np.einsum("ij,ij->i", normals[a], normals[b])) >= 1.0 - 1e-6
        keep[two[parallel]] = True
    return keep


_UP_TOL = 1e-6  # |n_z| below which a face is vertical (a wall, a gable end, a shed's high wall)


def _kind(normal: np.ndarray) -> int:
    """Ground faces look down, walls are vertical, every face looking up is roof (flat or sloped:
    the solids have no other faces)."""
    if normal[2] > _UP_TOL:
        return ROOF
    if normal[2] < -0.5:
        return GROUND
    return WALL


def slope_azimuth(normal: np.ndarray) -> tuple[float | None, float | None]:
    """A roof face's slope (degrees from horizontal) and the azimuth of its downhill direction
    (degrees clockwise from north, +y); the azimuth is None on a flat face."""
    nz = float(np.clip(normal[2], -1.0, 1.0))
    slope = float(np.degrees(np.arccos(nz)))
    if slope < 1e-7:
        return 0.0, None
    return slope, float(np.degrees(np.arctan2(normal[0], normal[1])) % 360.0)


def merge_coplanar(raw: RawMesh, minimal: bool = True) -> MergedMesh:
    """Merge the raw union into polygonal surfaces.

    ``minimal``: drop vertices where fewer than three surfaces meet and re-triangulate each surface
    with earcut (the fewest faces). Otherwise every union vertex is kept and each surface keeps the
    union's own triangles: more faces, but closed whatever the geometry (the fallback for rare
    near-degenerate inputs, e.g. walls that touch up to float rounding).
    """
    v, f = raw.vertices, raw.faces
    cluster, normals = cluster_planes(raw)
    pairs = np.unique(np.stack([f.ravel(), np.repeat(cluster, 3)], axis=1), axis=0)
    keep = _corner_vertices(pairs, normals, len(v)) if minimal else np.bincount(f.ravel(), minlength=len(v)) > 0
    areas = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)

    found = []  # (layer, kind, cluster, exterior, holes, triangles)
    for c in range(len(normals)):
        members = np.flatnonzero(cluster == c)
        normal = normals[c]
        i, j = _projection(normal)
        p2_of = lambda k: v[k, [i, j]]  # noqa: E731
        loops = [[k for k in loop if keep[k]] for loop in _boundary_loops(f[members], p2_of)]
        for ring in loops:
            if len(ring) < 3:
                raise CompileError("degenerate_surface", f"a face ring keeps only {len(ring)} vertices")
        rings = [r for loop in loops for r in _simple_rings(loop)]
        ring_area = [_ring_area(v[r][:, [i, j]]) for r in rings]
        outer = int(np.argmax(np.abs(ring_area)))
        if any(len(r) < 3 for r in rings) or any(k != outer and a * ring_area[outer] > 0 for k, a in enumerate(ring_area)):
            if minimal:
                raise CompileError("degenerate_surface", "a face boundary pinches into a spike or two outer rings")
            rings = loops  # the union's triangles stay closed; the rings are as the walk found them
            ring_area = [_ring_area(v[r][:, [i, j]]) for r in rings]
            outer = int(np.argmax(np.abs(ring_area)))
        exterior = rings[outer]
        holes = [r for k, r in enumerate(rings) if k != outer]
        order = [exterior] + holes
        tris = _triangulate(v[:, [i, j]], order, 1e-9 * raw.scale_m) if minimal else f[members]
        layer_area = np.bincount(raw.tri_layer[members], weights=areas[members])
        found.append((int(np.argmax(layer_area)), _kind(normal), c, exterior, holes, tris))
    found.sort(key=lambda s: (s[0], s[1], s[2]))

    new_index = np.cumsum(keep) - 1
    surfaces, faces, kinds, layers, owner = [], [], [], [], []
    for s, (layer, kind, cid, exterior, holes, tris) in enumerate(found):
        slope, azimuth = slope_azimuth(normals[cid]) if kind == ROOF else (None, None)
        surfaces.append(Surface(kind, layer, _rotate(new_index[exterior]), tuple(_rotate(new_index[h]) for h in holes),
                                slope, azimuth))
        faces.append(new_index[tris])
        kinds.append(np.full(len(tris), kind, np.uint8))
        layers.append(np.full(len(tris), layer, np.int32))
        owner.append(np.full(len(tris), s, np.int32))
    return MergedMesh(
        vertices=v[keep].copy(),
        faces=np.concatenate(faces).astype(np.int64),
        face_kind=np.concatenate(kinds),
        face_layer=np.concatenate(layers),
        face_surface=np.concatenate(owner),
        surfaces=tuple(surfaces),
    )


def _triangulate(p2: np.ndarray, rings: list[list[int]], tol: float) -> np.ndarray:
    """Counter-clockwise triangles (vertex ids) of a polygon with holes given as vertex-id rings.

    Earcut drops vertices that lie on a straight edge (they make zero-area ears), but such vertices
    are needed: a neighbouring face meets there, and leaving them out would open a T-junction. So
    they are taken out before earcut and put back by splitting the one triangle on their edge.
    """
    import mapbox_earcut

    kept_rings, inserts = [], {}  # inserts: directed edge (a, b) -> vertices strictly between
    for ring in rings:
        pts = p2[ring]
        prev, nxt = prev_rows(pts), next_rows(pts)
        chord = nxt - prev
        length = np.linalg.norm(chord, axis=1)
        off_line = np.abs(chord[:, 0] * (pts - prev)[:, 1] - chord[:, 1] * (pts - prev)[:, 0]) / np.maximum(length, 1e-300)
        between = np.einsum("ij,ij->i", pts - prev, chord) > 0
        collinear = (off_line <= tol) & between & (np.einsum("ij,ij->i", nxt - pts, chord) > 0)
        if collinear.all() or (~collinear).sum() < 3:
            raise CompileError("degenerate_surface", "a face ring has fewer than 3 corners")
        kept = [k for k, c in zip(ring, collinear) if not c]
        start = int(np.flatnonzero(~collinear)[0])
        cycle = ring[start:] + ring[:start]
        anchor, pending = cycle[0], []
        for k in cycle[1:] + cycle[:1]:
            if collinear[ring.index(k)]:
                pending.append(k)
            else:
                if pending:
                    inserts[(anchor, k)] = pending
                anchor, pending = k, []
        kept_rings.append(kept)
    flat = np.concatenate(kept_rings)
    pts2 = p2[flat]
    ends = np.cumsum([len(r) for r in kept_rings]).astype(np.uint32)
    idx = np.asarray(mapbox_earcut.triangulate_float64(pts2, ends), dtype=np.int64).reshape(-1, 3)
    expected = len(flat) + 2 * (len(kept_rings) - 1) - 2
    if len(idx) != expected:
        raise CompileError("triangulation_failed", f"earcut gave {len(idx)} triangles for a face that needs {expected}")
    tri2 = pts2[idx]
    e1, e2 = tri2[:, 1] - tri2[:, 0], tri2[:, 2] - tri2[:, 0]
    signed = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    idx[signed < 0] = idx[signed < 0][:, ::-1]
    tris = [tuple(t) for t in flat[idx].tolist()]
    if not inserts:
        return np.asarray(tris, dtype=np.int64)
    out, work = [], tris[::-1]
    while work:  # a triangle may hold several such edges: split one, re-examine the pieces
        a, b, c = work.pop()
        for x, y, z in ((a, b, c), (b, c, a), (c, a, b)):
            if (x, y) in inserts:
                chain = [x, *inserts.pop((x, y)), y]
                work.extend((chain[k], chain[k + 1], z) for k in range(len(chain) - 1))
                break
        else:
            out.append((a, b, c))
    if inserts:
        raise CompileError("triangulation_failed", "a straight-edge vertex found no triangle on its edge")
    return np.asarray(out, dtype=np.int64)


def _rotate(ring: np.ndarray) -> tuple[int, ...]:
    """The ring started at its smallest vertex index (same cycle, deterministic start)."""
    k = int(np.argmin(ring))
    return tuple(int(x) for x in np.concatenate([ring[k:], ring[:k]]))  # np.roll(ring, -k)
