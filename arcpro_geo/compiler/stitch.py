"""The union of solids that stand side by side: plan-disjoint groups of roots joined along shared walls.

Roots whose footprints only share stretches of boundary (a terrace split along its party walls, a
house with an annex) meet in vertical planes. A boolean kernel sees the two solids' wall triangles
there as coplanar only up to float rounding once the wall is not axis-aligned, and where the walls'
triangulations differ (a pitched roof's side wall against its neighbour's lower wall) it keeps a
zero-thickness fold of both walls: closed and manifold, but self-intersecting (val3dity 306) or
non-manifold once the faces are merged (303).

Such a union needs no 3D boolean at all. Each group (roots that overlap in plan, with their
subtrees) is built on its own (:func:`~.build.union_prisms`); in every vertical plane that two
groups share, the walls of either that face the other are cut against each other in the plane's own
2D frame (position along the wall, height): what both cover is inside the building and goes, what
only one covers is the exposed part of its wall (the gable end above a lower neighbour's eaves) and
stays. The pieces are re-triangulated, their vertices snapped to the solids' own, and every vertex
that lies inside another triangle's edge is inserted there, so the result is closed without
T-junctions. Nothing but the shared walls changes, so the union is exact.
"""
from __future__ import annotations

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from arcpro_geo.dsl import Program, Tolerance

from .build import RawMesh, _closed, program_scale, union_prisms
from .errors import CompileError
from .merge import _triangulate, _UnionFind
from .parts import _normal2, group_roots, shared_lines
from .postcheck import _tri_areas
from .volume import GRID_M


def plan_groups(program: Program, tol: Tolerance) -> list[Program]:
    """``program`` split into groups of roots that overlap in plan (with their subtrees)."""
    return group_roots(program, lambda a, b: a.intersection(b).area > tol.area)


class _Assembly:
    """The stitched union in the making: vertices, and triangles with their layer and group."""

    def __init__(self, raws: list[RawMesh], layer_maps: list[np.ndarray], snap: float):
        self.snap = snap
        v = np.concatenate([raw.vertices for raw in raws])
        # the groups' shared corners are the program's exact coordinates: weld them into one vertex
        uf = _UnionFind(len(v))
        for a, b in cKDTree(v - v.min(axis=0)).query_pairs(snap, output_type="ndarray").tolist():
            uf.union(a, b)
        root = np.array([uf.find(k) for k in range(len(v))])
        # only the welded vertices stay: a cut's corner looked up by position (:meth:`vertex`) must
        # find the one its neighbours' triangles use, not a duplicate the weld replaced (which may
        # lie nearer to it by a few picometres and left the stitched solid open)
        kept, rep = np.unique(root, return_inverse=True)
        self.vertices = v[kept].copy()
        self.tris: list[tuple[int, int, int, int, int]] = []  # a, b, c, layer, group
        n = 0
        for g, (raw, to_full) in enumerate(zip(raws, layer_maps)):
            for (a, b, c), layer in zip((raw.faces + n).tolist(), to_full[raw.tri_layer].tolist()):
                self.tris.append((int(rep[a]), int(rep[b]), int(rep[c]), int(layer), g))
            n += len(raw.vertices)

    def vertex(self, p: np.ndarray) -> int:
        """The id of the vertex at ``p`` (within the snap distance), added when there is none."""
        d = np.linalg.norm(self.vertices - p, axis=1)
        k = int(np.argmin(d))
        if d[k] <= self.snap:
            return k
        self.vertices = np.vstack([self.vertices, p[None, :]])
        return len(self.vertices) - 1

    def faces(self) -> np.ndarray:
        return np.asarray([t[:3] for t in self.tris], dtype=np.int64).reshape(-1, 3)


def _cut_plane(asm: _Assembly, gi: int, gj: int, p: np.ndarray, u: np.ndarray, eps: float, min_area: float) -> None:
    """Cut group ``gi``'s and group ``gj``'s walls in one shared vertical plane against each other."""
    v, f = asm.vertices, asm.faces()
    normal = _normal2(u)
    on = (np.abs((v[:, :2] - p) @ normal) <= eps)[f].all(axis=1)
    side = np.sign(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, :2] @ normal)
    group = np.array([t[4] for t in asm.tris])
    mine = np.flatnonzero(on & (group == gi) & (side != 0))
    theirs = np.flatnonzero(on & (group == gj) & (side != 0))
    if not len(mine) or not len(theirs):
        return
    if len(set(side[mine])) != 1 or len(set(side[theirs])) != 1 or side[mine[0]] == side[theirs[0]]:
        raise CompileError("stitch_failed", "walls in a shared plane do not face each other")
    t_of = (v[:, :2] - p) @ u

    def area2d(tris: np.ndarray):
        return shapely.union_all([Polygon(np.column_stack([t_of[t], v[t, 2]])) for t in f[tris]], grid_size=GRID_M)

    area_i, area_j = area2d(mine), area2d(theirs)
    if shapely.intersection(area_i, area_j, grid_size=GRID_M).area <= min_area:
        return
    new = []
    for g, keep_area, src in ((gi, shapely.difference(area_i, area_j, grid_size=GRID_M), mine),
                              (gj, shapely.difference(area_j, area_i, grid_size=GRID_M), theirs)):
        sign = side[src[0]]
        layer = asm.tris[int(src[np.argmax(_tri_areas(v, f[src]))])][3]
        for poly in getattr(keep_area, "geoms", [keep_area]):
            if not isinstance(poly, Polygon) or poly.area <= min_area:
                continue
            poly = orient(poly, 1.0)  # exterior counter-clockwise, holes clockwise, as _triangulate expects
            rings = []
            for ring in [poly.exterior, *poly.interiors]:
                r: list[int] = []
                for tt, z in np.asarray(ring.coords)[:-1]:
                    k = asm.vertex(np.array([p[0] + tt * u[0], p[1] + tt * u[1], z]))
                    if not r or r[-1] != k:
                        r.append(k)
                while len(r) > 1 and r[0] == r[-1]:
                    r.pop()
                if len(r) >= 3:
                    rings.append(r)
            if not rings:
                continue
            local = sorted({k for r in rings for k in r})
            pos = {k: n for n, k in enumerate(local)}
            lv = asm.vertices[local]
            p2 = np.column_stack([(lv[:, :2] - p) @ u, lv[:, 2]])
            for tri in _triangulate(p2, [[pos[k] for k in r] for r in rings], eps).tolist():
                a, b, c = (local[x] for x in tri)
                w = asm.vertices
                if np.sign(np.cross(w[b] - w[a], w[c] - w[a])[:2] @ normal) != sign:
                    b, c = c, b
                new.append((a, b, c, layer, g))
    dead = set(mine.tolist()) | set(theirs.tolist())
    asm.tris = [t for k, t in enumerate(asm.tris) if k not in dead] + new


def _clean_triangles(v: np.ndarray, f: np.ndarray, eps: float) -> np.ndarray:
    """(T,) bool: the triangles that :func:`_split_t_junctions` keeps as they are, found for all of
    them at once: every edge longer than ``2 eps`` and no vertex within ``2 eps`` of an edge's line
    more than ``eps / 2`` inside its ends. Those margins are wider than the exact test's (``eps``)
    by far more than rounding, so every triangle that test would split, drop or refuse is left to
    it; the rest need no test."""
    if not len(f):
        return np.zeros(0, dtype=bool)
    x = v[f].reshape(-1, 3)  # each triangle's edges x -> y, in the exact test's order
    d = v[f[:, [1, 2, 0]]].reshape(-1, 3) - x  # np.roll(f, -1, axis=1)
    length2 = (d * d).sum(axis=1)
    length = np.sqrt(length2)
    near = np.zeros(len(x), dtype=bool)
    step = max(1, 2 ** 20 // max(3 * len(v), 1))
    for lo in range(0, len(x), step):  # (edges, vertices, xyz) in blocks of about a million values
        rel = v[None, :, :] - x[lo:lo + step, None, :]
        s = np.einsum("evk,ek->ev", rel, d[lo:lo + step]) / np.maximum(length2[lo:lo + step, None], 1e-300)
        dist = np.sqrt(((rel - s[..., None] * d[lo:lo + step, None, :]) ** 2).sum(axis=2))
        L = length[lo:lo + step, None]
        near[lo:lo + step] = ((dist <= 2 * eps) & (s * L > eps / 2) & ((1 - s) * L > eps / 2)).any(axis=1)
    return (~near & (length > 2 * eps)).reshape(-1, 3).all(axis=1)


def _split_t_junctions(asm: _Assembly, eps: float, prefilter: bool = True) -> None:
    """Insert every vertex that lies inside a triangle's edge into that edge (splitting the
    triangle), until no edge has a vertex in its interior. ``prefilter`` passes the triangles
    :func:`_clean_triangles` clears without testing them one by one (the same result, tested)."""
    v = asm.vertices
    work, out = list(asm.tris), []
    original = len(work) if prefilter else 0  # the original triangles not yet taken: the bottom of the stack
    if prefilter:  # the first pass's answer for most of them, found at once
        clean = _clean_triangles(v, np.asarray([t[:3] for t in work], dtype=np.int64).reshape(-1, 3), eps)
    # A vertex lies inside the edges of at most the two triangles beside that edge, so a closed
    # assembly needs a few splits per vertex; more means the splits feed each other (near-collinear
    # slivers within eps of one another): refused, not looped on.
    budget = 8 * len(v) + 2 * len(work)
    while work:
        if len(work) <= original:  # an original triangle: those without a vertex near an edge stay as they are
            original = len(work) - 1
            if clean[original]:
                out.append(work.pop())
                continue
        a, b, c, layer, g = work.pop()
        for x, y, z in ((a, b, c), (b, c, a), (c, a, b)):
            d = v[y] - v[x]
            length2 = float(d @ d)
            if length2 <= eps * eps:
                raise CompileError("stitch_failed", "a stitched triangle has an edge of no length")
            s = (v - v[x]) @ d / length2
            dist = np.linalg.norm(v - v[x] - s[:, None] * d, axis=1)
            inner = np.flatnonzero((dist <= eps) & (s * np.sqrt(length2) > eps) & ((1 - s) * np.sqrt(length2) > eps))
            if len(inner):
                if z in inner.tolist():
                    # flat: its third vertex lies on this edge. Dropped, it leaves the edge x-y of
                    # the neighbour across it with z inside, which this pass splits there: the
                    # neighbours across x-z and z-y then meet it (a split would give x-z-z)
                    break
                m = int(inner[np.argmin(np.abs(s[inner] - 0.5))])
                budget -= 1
                if budget < 0:
                    raise CompileError("stitch_failed", "splitting the stitched triangles at their T-junctions "
                                       "does not end (near-collinear slivers)")
                work += [(x, m, z, layer, g), (m, y, z, layer, g)]
                break
        else:
            out.append((a, b, c, layer, g))
    asm.tris = out


def stitch_groups(program: Program, groups: list[Program], tol: Tolerance) -> RawMesh:
    """The union of ``groups`` (plan-disjoint parts of ``program``), their shared walls cut against
    each other in their planes instead of by a 3D boolean. Raises :class:`CompileError`
    (``stitch_failed``) where the result would not be closed."""
    scale = program_scale(program)
    eps = 1e-8 * scale
    index = {l.name: i for i, l in enumerate(program.layers)}
    raws = [union_prisms(g) for g in groups]
    maps = [np.array([index[l.name] for l in g.layers], dtype=np.int32) for g in groups]
    asm = _Assembly(raws, maps, eps)
    outlines = [shapely.union_all([Polygon(r.contour) for r in g.roots()]) for g in groups]
    for i in range(len(groups)):
        for j in range(i + 1, len(groups)):
            if outlines[i].distance(outlines[j]) > tol.length:
                continue
            for p, u in shared_lines(outlines[i], outlines[j], tol.length, eps):
                _cut_plane(asm, i, j, p, u, eps, (eps * scale))
    _split_t_junctions(asm, eps)
    faces = asm.faces()
    keep = _tri_areas(asm.vertices, faces) > 0.5 * eps * eps
    faces = faces[keep]
    if not _closed(faces):
        raise CompileError("stitch_failed", "the stitched shared walls leave the solid open")
    used = np.zeros(len(asm.vertices), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    layers = np.asarray([t[3] for t in asm.tris], dtype=np.int32)[keep]
    return RawMesh(asm.vertices[used], remap[faces], layers, scale)
