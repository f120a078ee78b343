"""Streaming assignment of points to footprints.

Each chunk is bucketed into a coarse grid (cells of ``INDEX_CELL_M``) by one stable sort, so the
points near a footprint are a few contiguous slices; an STRtree over the footprints' search
envelopes picks the footprints a chunk can touch, and ``shapely.contains_xy`` on prepared polygons
does the vectorised point-in-polygon test. Only the points that end up in some footprint (or its
ground ring) are kept, as per-footprint lists of small arrays: memory is bounded by the
per-building point sets, never by the cloud.

Membership rules:
- a point inside a footprint belongs to it (to each, if footprints overlap);
- a point in the ``buffer_m`` band outside a footprint belongs to every footprint whose band it
  falls in, unless it lies inside another footprint proper;
- the ground ring is the band ``ground_ring_m`` wide around the footprint (holes included), where
  ground candidates for the ground-height estimate are collected.
Within each footprint, points keep their file/chunk/point order, so chunk size cannot change the
result (tests/test_tiling_assign.py checks chunked == whole-file).

Two ways to the same sets (``method``): ``"raster"`` (the default) looks every point up in a raster
of footprint ids (``footprint_raster.FootprintRaster``) in one vectorised pass per chunk and tests
only the points of cells a boundary passes through exactly; ``"exact"`` (the plain path) tests
every point of a footprint's search box with ``shapely.contains_xy``.
tests/test_tiling_fast.py checks that both give the same points, point for point.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from .types import Footprint, PointChunk

INDEX_CELL_M = 16.0  # bucket size of the per-chunk grid index
ASSIGN_METHODS = ("raster", "exact")


@dataclass
class _Parts:
    """Growing per-footprint buffers (lists of per-chunk arrays, concatenated once at the end)."""

    xyz: list = field(default_factory=list)
    cls: list = field(default_factory=list)
    ring_z: list = field(default_factory=list)
    ring_cls: list = field(default_factory=list)
    sources: set = field(default_factory=set)


@dataclass(frozen=True, eq=False)
class AssignedPoints:
    """All points gathered for one footprint, in input order."""

    xyz: np.ndarray  # (N, 3) float64 CRS units, inside the (buffered) footprint
    classification: np.ndarray | None  # (N,) uint8
    ring_z: np.ndarray  # (M,) float64 z of the points in the ground ring
    ring_classification: np.ndarray | None  # (M,) uint8
    n_files: int


class PointAssigner:
    """Accumulates per-footprint point sets from a stream of ``PointChunk``s."""

    def __init__(self, footprints: list[Footprint], buffer_m: float, ground_ring_m: float,
                 method: str = "raster", n_collect: int | None = None):
        """``n_collect``: only the first ``n_collect`` footprints gather points (all by default); the
        others are there for their polygons alone, which keep band points away from the first
        ones exactly as in a pass over all of them (a pass over a group of footprints lists the
        neighbours whose polygons meet the group's bands after the group)."""
        if method not in ASSIGN_METHODS:
            raise ValueError(f"PointAssigner: method must be one of {', '.join(ASSIGN_METHODS)}, got {method!r}")
        self.method = method
        self.footprints = list(footprints)
        self.n_collect = len(self.footprints) if n_collect is None else int(n_collect)
        if not 0 <= self.n_collect <= len(self.footprints):
            raise ValueError(f"PointAssigner: n_collect must be in [0, {len(self.footprints)}], got {n_collect}")
        polys = np.array([f.polygon for f in self.footprints], dtype=object)
        self._core = polys
        self._band = shapely.buffer(polys, buffer_m) if buffer_m > 0 else None
        reach = max(buffer_m, ground_ring_m)
        outer = shapely.buffer(polys, ground_ring_m) if ground_ring_m > 0 else None
        self._ring = shapely.difference(outer, polys) if outer is not None else None
        if reach <= 0:
            search = polys
        elif outer is not None and reach == ground_ring_m:  # the same buffer, computed once
            search = outer
        elif self._band is not None and reach == buffer_m:
            search = self._band
        else:
            search = shapely.buffer(polys, reach)
        self._bounds = shapely.bounds(search)  # (F, 4)
        for arr in (self._core, self._band, self._ring):
            if arr is not None:
                shapely.prepare(arr)
        self._parts = [_Parts() for _ in self.footprints]
        self._raster = self._tree = self._neighbours = None
        if method == "raster" and self.footprints:
            from .footprint_raster import FootprintRaster

            self._raster = FootprintRaster([self._core, self._band, self._ring], self._bounds)
        elif self.footprints:
            self._tree = shapely.STRtree(search)
            self._neighbours = self._band_neighbours() if self._band is not None else None
        self.classified = False  # whether any chunk carried a classification
        self.class_totals: dict[int, int] = {}  # LAS class -> points seen in the whole stream
        self.n_points = 0
        self.n_held = 0  # points held now (the footprints' own points and their ring points)
        self.peak_held = 0  # the most held at once

    @property
    def search_bounds(self) -> np.ndarray:
        """(n_collect, 4) boxes holding every point a gathering footprint can take (its polygon,
        band and ring): a chunk of points outside all of them adds nothing."""
        return self._bounds[:self.n_collect]

    def _held(self, n: int) -> None:
        self.n_held += n
        if self.n_held > self.peak_held:
            self.peak_held = self.n_held

    def _band_neighbours(self) -> list[np.ndarray]:
        tree = shapely.STRtree(self._core)
        pairs = tree.query(self._band, predicate="intersects")
        nb: list[list[int]] = [[] for _ in self.footprints]
        for a, b in zip(*pairs):
            if a != b:
                nb[int(a)].append(int(b))
        return [np.array(sorted(v), dtype=np.int64) for v in nb]

    def add(self, chunk: PointChunk) -> None:
        n = len(chunk)
        self.n_points += n
        if chunk.classification is not None:
            self.classified = True
            counts = np.bincount(chunk.classification, minlength=256)
            for v in np.flatnonzero(counts).tolist():
                self.class_totals[v] = self.class_totals.get(v, 0) + int(counts[v])
        if n == 0 or not self.footprints:
            return
        if self._raster is not None:
            self._add_raster(chunk)
            return
        x0, y0, x1, y1 = chunk.bounds
        candidates = self._tree.query(shapely.box(x0, y0, x1, y1))
        if candidates.size == 0:
            return
        candidates = candidates[candidates < self.n_collect]
        if candidates.size == 0:
            return
        index = _ChunkIndex(chunk.x, chunk.y, x0, y0)
        for fi in np.sort(candidates):
            idx = index.points_in_box(self._bounds[fi])
            if idx.size:
                self._assign(int(fi), chunk, idx)

    def _assign(self, fi: int, chunk: PointChunk, idx: np.ndarray) -> None:
        x, y = chunk.x[idx], chunk.y[idx]
        core = shapely.contains_xy(self._core[fi], x, y)
        if self._band is not None:
            band = shapely.contains_xy(self._band[fi], x, y) & ~core
            if band.any() and self._neighbours[fi].size:
                bi = np.flatnonzero(band)
                for nb in self._neighbours[fi]:
                    band[bi[shapely.contains_xy(self._core[nb], x[bi], y[bi])]] = False
            keep = core | band
        else:
            keep = core
        parts = self._parts[fi]
        cls = chunk.classification
        if keep.any():
            k = idx[keep]
            parts.xyz.append(np.column_stack([chunk.x[k], chunk.y[k], chunk.z[k]]))
            parts.cls.append(cls[k] if cls is not None else None)
            parts.sources.add(chunk.source)
            self._held(k.size)
        if self._ring is not None:
            ring = shapely.contains_xy(self._ring[fi], x, y)
            if ring.any():
                r = idx[ring]
                parts.ring_z.append(chunk.z[r])
                parts.ring_cls.append(cls[r] if cls is not None else None)
                self._held(r.size)

    def _add_raster(self, chunk: PointChunk) -> None:
        """All footprints at once: raster lookup, exact tests on boundary cells, one grouping sort."""
        r = self._raster
        x, y = chunk.x, chunk.y
        pidx, entry = r.lookup(x, y)
        if pidx.size == 0:
            return
        core = r.resolve(0, entry, pidx, x, y)
        if self._band is not None:
            band = r.resolve(1, entry, pidx, x, y) & ~core
            if band.any():
                # a band point inside any footprint proper belongs to that one only (plain path:
                # the neighbours whose core meets the band; a core holding the point is one)
                n_core = np.bincount(pidx[core], minlength=len(chunk))
                band &= n_core[pidx] == 0
            keep = core | band
        else:
            keep = core
        fi = r.entry_group[entry]
        cls = chunk.classification
        for sel, ring in ((keep, False), (r.resolve(2, entry, pidx, x, y) if self._ring is not None else None, True)):
            if sel is None:
                continue
            hit = np.flatnonzero(sel)
            if hit.size and self.n_collect < len(self.footprints):
                hit = hit[fi[hit] < self.n_collect]  # the neighbours listed for their polygons gather nothing
            if hit.size == 0:
                continue
            self._held(hit.size)
            f = fi[hit]
            order = np.argsort(f, kind="stable")  # by footprint, point order kept within each
            f, pts = f[order].astype(np.int64), pidx[hit[order]]
            cuts = np.flatnonzero(np.diff(f)) + 1
            starts, ends = np.r_[0, cuts], np.r_[cuts, f.size]
            z = chunk.z[pts]
            c = cls[pts] if cls is not None else None
            if ring:
                for a, b in zip(starts.tolist(), ends.tolist()):
                    parts = self._parts[int(f[a])]
                    parts.ring_z.append(z[a:b])
                    parts.ring_cls.append(c[a:b] if c is not None else None)
            else:
                xyz = np.column_stack([x[pts], y[pts], z])
                for a, b in zip(starts.tolist(), ends.tolist()):
                    parts = self._parts[int(f[a])]
                    parts.xyz.append(xyz[a:b])
                    parts.cls.append(c[a:b] if c is not None else None)
                    parts.sources.add(chunk.source)

    def has_candidates(self) -> bool:
        """Whether any footprint holds a point of its own (or of its buffer band) yet."""
        return any(p.xyz for p in self._parts)

    def take(self, fi: int) -> AssignedPoints:
        """The points of footprint ``fi``; frees its buffers (each footprint is taken once)."""
        p = self._parts[fi]
        self._parts[fi] = _Parts()
        self.n_held -= sum(len(a) for a in p.xyz) + sum(len(a) for a in p.ring_z)
        xyz = np.concatenate(p.xyz) if p.xyz else np.empty((0, 3), np.float64)
        ring_z = np.concatenate(p.ring_z) if p.ring_z else np.empty(0, np.float64)
        return AssignedPoints(xyz, _cat_classes(p.cls, [len(a) for a in p.xyz], self.classified), ring_z,
                              _cat_classes(p.ring_cls, [len(a) for a in p.ring_z], self.classified),
                              len(p.sources))


def _cat_classes(parts: list, lengths: list[int], classified: bool) -> np.ndarray | None:
    """Concatenated classes, or None for an unclassified stream.

    In a mix of classified and unclassified files, points of the latter get class 0 (ASPRS
    "created, never classified").
    """
    if not classified:
        return None
    filled = [c if c is not None else np.zeros(n, np.uint8) for c, n in zip(parts, lengths)]
    return np.concatenate(filled).astype(np.uint8) if filled else np.zeros(0, np.uint8)


class _ChunkIndex:
    """Points of one chunk sorted by grid cell (stable), for fast box queries."""

    def __init__(self, x: np.ndarray, y: np.ndarray, x0: float, y0: float):
        self.x0, self.y0 = x0, y0
        ix = ((x - x0) // INDEX_CELL_M).astype(np.int64)
        iy = ((y - y0) // INDEX_CELL_M).astype(np.int64)
        self.nx, self.ny = int(ix.max()) + 1, int(iy.max()) + 1
        key = ix * self.ny + iy
        self.order = np.argsort(key, kind="stable")
        self.keys = key[self.order]
        self.x, self.y = x, y

    def points_in_box(self, b: np.ndarray) -> np.ndarray:
        """Indices (ascending, i.e. input order) of the points inside box b = (x0, y0, x1, y1)."""
        cx0 = max(int((b[0] - self.x0) // INDEX_CELL_M), 0)
        cx1 = min(int((b[2] - self.x0) // INDEX_CELL_M), self.nx - 1)
        cy0 = max(int((b[1] - self.y0) // INDEX_CELL_M), 0)
        cy1 = min(int((b[3] - self.y0) // INDEX_CELL_M), self.ny - 1)
        if cx0 > cx1 or cy0 > cy1:
            return np.empty(0, np.int64)
        rows = np.arange(cx0, cx1 + 1, dtype=np.int64) * self.ny
        lo = np.searchsorted(self.keys, rows + cy0, side="left")
        hi = np.searchsorted(self.keys, rows + cy1, side="right")
        if not np.any(hi > lo):
            return np.empty(0, np.int64)
        idx = np.concatenate([self.order[a:b_] for a, b_ in zip(lo, hi) if b_ > a])
        idx.sort()
        px, py = self.x[idx], self.y[idx]
        inside = (px >= b[0]) & (px <= b[2]) & (py >= b[1]) & (py <= b[3])
        return idx[inside]
