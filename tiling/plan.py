"""The tiling stage end to end: ``TilingPlan.prepare`` checks everything, then streams tiles.

``prepare`` opens every point header, resolves the CRS, reads and reprojects the footprints,
checks that points and footprints overlap and lays the footprints on the tile grid: every
configuration or input error surfaces here, before any point data is read. Then
``iter_building_tiles`` streams the points chunk by chunk and yields one ``BuildingTile`` per
footprint (tile by tile, footprint order within a tile), in groups of tiles whose points fit
``TilingOptions.group_points``: one pass over every file for the first group (and the class
totals, the terrain raster, the summary), then, for each later group, only the blocks of points
that reach its footprints again. A footprint belongs to exactly the
tile that holds its anchor (a point inside the polygon), so a building on a tile border is
processed once, whole; passing ``tiles=`` restricts a pass to some tiles, which is the unit of
parallel work (each worker streams the files but keeps only its tiles' buildings).
"""
from __future__ import annotations

import itertools
import logging
import math
import os
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

import numpy as np
import shapely

from .assign import PointAssigner
from .crs import crs_name, format_bounds
from .errors import FootprintFileError, MissingCRSError, NoOverlapError
from .footprints import FootprintSet, read_footprints
from .ground import estimate_ground, estimate_ground_dtm, select_building_points, unclassified_fallback
from .options import AUTO_BUILDING_CLASSES, TilingOptions
from .points import PointSource, SourceInfo, open_point_source, resolve_points_crs
from .raster import CloudRaster, GroundModel, ground_model
from .types import BuildingTile, Footprint, TileStats

log = logging.getLogger(__name__)

TileKey = tuple[int, int]


@dataclass(frozen=True)
class FootprintStats:
    """Outcome of tiling for one footprint (also for rejected and empty ones)."""

    id: str
    index: int
    tile: TileKey | None
    status: str  # "ok" | "no_points" | "too_few_points" | "rejected"
    reason: str | None  # e.g. "outside_cloud", "no_points", "too_few_points", "too_small", ...
    message: str | None
    extent: str | None  # "inside" | "partial" | "outside" (None for rejected)
    n_points: int = 0  # selected points handed to the model
    n_candidates: int = 0  # points inside the (buffered) footprint before selection
    ground_z: float = float("nan")
    ground_method: str | None = None
    n_files: int = 0
    note: str | None = None  # how the points were selected when the usual rule found none


@dataclass(frozen=True)
class FileStats:
    path: str
    format: str
    n_points_header: int
    n_points_read: int
    n_nonfinite_dropped: int
    crs_in_file: str | None
    conversion: str | None = None  # reprojection / z unit conversion applied to this file


@dataclass(frozen=True)
class TilingSummary:
    crs: str | None
    files: tuple[FileStats, ...]
    footprints: tuple[FootprintStats, ...]  # in footprint file order
    selection: str  # the class/height rule that was applied
    n_points_read: int
    elapsed_s: float
    ground_model: str | None = None  # "csf" / "ground_classes" terrain model, None: per-footprint ring

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for s in self.footprints:
            out[s.status] = out.get(s.status, 0) + 1
        return out

    def ids_with_status(self, status: str) -> list[str]:
        return [s.id for s in self.footprints if s.status == status]


@dataclass(frozen=True)
class PassStats:
    """How the last pass went in groups (``TilingPlan.pass_stats``)."""

    group_points: int  # the budget (TilingOptions.group_points; 0: one group)
    groups: tuple[int, ...]  # footprints per group, in order
    peak_points_held: int  # the most points (a footprint's own and its ring's) the assigner held at once
    n_points_reread: int  # points the groups after the first read again (0 for one group)


#: points per block of the first pass's index of x/y boxes (the unit a later group reads again; the
#: LAZ writers' default chunk is 50,000 points, so a seek to a block decodes no point before it)
INDEX_BLOCK = 50_000


class _BlockIndex:
    """The x/y box of every block of ``INDEX_BLOCK`` points of one file, as the first pass read it
    (a chunk from which non-finite points were dropped is one block: it is read again whole)."""

    def __init__(self):
        self._rows: list[np.ndarray] = []  # (k, 6): start, stop, x0, y0, x1, y1

    def add(self, chunk) -> None:
        n = len(chunk)
        if n == 0:
            return
        a = chunk.offset
        if chunk.n_nonfinite_dropped or n <= INDEX_BLOCK:
            self._rows.append(np.array([[a, a + n + chunk.n_nonfinite_dropped, *chunk.bounds]], dtype=np.float64))
            return
        cuts = np.arange(0, n, INDEX_BLOCK)
        ends = np.r_[cuts[1:], n]
        self._rows.append(np.column_stack([a + cuts, a + ends, np.minimum.reduceat(chunk.x, cuts),
                                           np.minimum.reduceat(chunk.y, cuts), np.maximum.reduceat(chunk.x, cuts),
                                           np.maximum.reduceat(chunk.y, cuts)]))

    def close(self) -> "_BlockIndex":
        rows = np.concatenate(self._rows) if self._rows else np.zeros((0, 6))
        self.start, self.stop = rows[:, 0].astype(np.int64), rows[:, 1].astype(np.int64)
        self.boxes = shapely.box(rows[:, 2], rows[:, 3], rows[:, 4], rows[:, 5])
        del self._rows
        return self

    def ranges(self, tree) -> list[tuple[int, int]]:
        """The ``[start, stop)`` point ranges of the blocks whose boxes meet a box of ``tree``,
        consecutive blocks merged."""
        if not len(self.boxes):
            return []
        hit = np.unique(tree.query(self.boxes, predicate="intersects")[0])
        out: list[tuple[int, int]] = []
        for i in hit.tolist():
            a, b = int(self.start[i]), int(self.stop[i])
            if out and out[-1][1] == a:
                out[-1] = (out[-1][0], b)
            else:
                out.append((a, b))
        return out


class TilingPlan:
    """Validated inputs of one tiling run; build it with ``TilingPlan.prepare``."""

    def __init__(self, sources: list[PointSource], footprint_set: FootprintSet, options: TilingOptions,
                 crs: str | None):
        self.sources = sources
        self.footprint_set = footprint_set
        self.options = options
        self.crs = crs
        self.footprints: tuple[Footprint, ...] = footprint_set.footprints
        self.coverage = _coverage([s.info for s in sources])
        self.tile_of: dict[str, TileKey] = {f.id: tile_key(f.anchor_xy, options.tile_size_m) for f in self.footprints}
        self._summary: TilingSummary | None = None
        self.ground: GroundModel | None = None  # the terrain model of the last pass (None: rings)
        self.pass_stats: PassStats | None = None  # how the last pass went in groups

    @classmethod
    def prepare(cls, point_paths: Iterable, footprints_path, options: TilingOptions | None = None) -> "TilingPlan":
        options = options or TilingOptions()
        paths = [os.fspath(p) for p in ([point_paths] if isinstance(point_paths, (str, os.PathLike)) else point_paths)]
        if not paths:
            from .errors import TilingConfigError

            raise TilingConfigError("tiling: no point files given")
        sources = [open_point_source(p, options.nonfinite) for p in paths]
        _check_finite_points(sources)
        crs = resolve_points_crs(sources, options.points_crs)
        fset = read_footprints(footprints_path, layer=options.layer, id_field=options.id_field,
                               target_crs=crs, source_crs=options.footprints_crs,
                               multipolygon=options.multipolygon, min_area_m2=options.min_area_m2,
                               merge_m=options.multipolygon_merge_m)
        if crs is None:
            if options.require_crs:
                hint = (f" (the footprints are in {fset.source_crs}; if the points are too, pass "
                        f"--points-crs {fset.source_crs})") if fset.source_crs else ""
                raise MissingCRSError(f"{sources[0].path} has no CRS record and no points CRS was given; pass "
                                      f"--points-crs EPSG:xxxx (points_crs=...){hint}", sources[0].path)
            log.warning("points have no CRS; assuming they share the footprints' CRS %s", fset.source_crs)
        plan = cls(sources, fset, options, crs_name(crs) if crs is not None else fset.crs)
        plan._check_overlap()
        return plan

    # -- checks -------------------------------------------------------------------------------
    def _check_overlap(self) -> None:
        fs = self.footprint_set
        if not self.footprints:
            reasons: dict[str, int] = {}
            for r in fs.rejected:
                reasons[r.reason] = reasons.get(r.reason, 0) + 1
            raise FootprintFileError(f"{fs.path}: none of its {len(fs.rejected)} features is a usable footprint "
                                     f"(rejected: {reasons}; first: {fs.rejected[0].message})", fs.path)
        if self.coverage is None:
            return
        polys = np.array([f.polygon for f in self.footprints], dtype=object)
        if shapely.intersects(polys, self.coverage).any():
            return
        pts = format_bounds(self.coverage.bounds, self.crs)
        read = format_bounds(fs.source_bounds, fs.source_crs) if fs.source_bounds else "?"
        moved = f", i.e. {format_bounds(fs.bounds, fs.crs)} after reprojection" if fs.source_crs != fs.crs else ""
        raise NoOverlapError(
            f"points and footprints do not overlap: points {pts} "
            f"({', '.join(os.path.basename(s.path) for s in self.sources)}); footprints {read}{moved} "
            f"({os.path.basename(fs.path)}). One of the CRSs is probably wrong: check --points-crs / "
            "--footprints-crs", fs.path)

    def _no_point_near_any_footprint(self, files: list[FileStats]) -> None:
        """The extents overlap, but not one point lies in or around any footprint: as fatal as no
        overlap at all (a city of skipped buildings would hide it)."""
        fs = self.footprint_set
        read = sum(f.n_points_read for f in files)
        raise NoOverlapError(
            f"not one of the {read} points read from {', '.join(os.path.basename(f.path) for f in files)} lies in or "
            f"around any of the {len(self.footprints)} footprints of {os.path.basename(fs.path)}, although their "
            f"extents overlap (points {format_bounds(self.coverage.bounds, self.crs)}, footprints "
            f"{format_bounds(fs.bounds, fs.crs)}); check --points-crs / --footprints-crs, or that these points "
            "belong to these footprints", fs.path)

    def extent_of(self, f: Footprint) -> str:
        if self.coverage is None:
            return "outside"
        if f.polygon.within(self.coverage):
            return "inside"
        return "partial" if f.polygon.intersects(self.coverage) else "outside"

    # -- tiles ----------------------------------------------------------------------------------
    def tiles(self) -> dict[TileKey, tuple[str, ...]]:
        """Tile key -> ids of the footprints it owns, in footprint order (keys ascending)."""
        out: dict[TileKey, list[str]] = {}
        for f in self.footprints:
            out.setdefault(self.tile_of[f.id], []).append(f.id)
        return {k: tuple(out[k]) for k in sorted(out)}

    def iter_building_tiles(self, tiles: Iterable[TileKey] | None = None,
                            progress: Callable[[int, int], None] | None = None) -> Iterator[BuildingTile]:
        """Stream the points and yield the buildings of ``tiles`` (all tiles by default).

        The footprints go in groups of whole tiles (``TilingOptions.group_points``, see
        ``_groups``), one after the other, so the points held at once are those of one group,
        not of the city. The first pass reads every file that reaches the footprints, as a pass
        over all of them at once would: the class totals, the terrain raster, the progress, the
        files' counts and the summary come from it, and it gathers the first group's points; each
        later group reads again only the parts of the files (blocks of ``INDEX_BLOCK`` points, by
        their x/y boxes noted in the first pass) that reach its footprints. The buildings come out
        as from one pass over all footprints: the same points in the same order, in tile order,
        footprint order within a tile. After the generator is exhausted, ``summary`` describes
        every footprint of those tiles and ``pass_stats`` the groups.
        """
        t0 = time.perf_counter()
        opts = self.options
        wanted = None if tiles is None else {tuple(t) for t in tiles}
        chosen = [f for f in self.footprints if wanted is None or self.tile_of[f.id] in wanted]
        order = sorted(range(len(chosen)), key=lambda i: (self.tile_of[chosen[i].id], i))
        groups = self._groups(chosen, order)
        nbtree = shapely.STRtree([f.polygon for f in chosen]) if len(groups) > 1 and opts.buffer_m > 0 else None
        first = self._group_assigner(chosen, groups[0] if groups else [], nbtree)
        raster = (CloudRaster.covering(self.coverage.bounds, opts.raster_cell_m)
                  if opts.ground_model != "ring" and self.coverage is not None else None)
        index: dict[int, _BlockIndex] | None = {} if len(groups) > 1 else None
        files, raster = self._stream(first, chosen, progress, raster, index)
        if wanted is None and len(groups) == 1 and chosen and not first.has_candidates():
            # every footprint was gathered in this pass and none got a point: say so now, before a
            # terrain model of a cloud that belongs elsewhere (CSF takes minutes over a wide raster)
            self._no_point_near_any_footprint(files)
        classes, selection = self._resolve_classes(first)
        self.ground = self._ground_model(first, raster)
        del raster
        if self.ground is not None and not classes:
            veg = (f", vegetation removed by {self.ground.vegetation_cue}" if self.ground.vegetation_cue != "none" else
                   ", vegetation kept: no return numbers nor colours") if opts.vegetation else ""
            selection += f" ({self.ground.method} terrain model{veg})"
        n_points, classified = first.n_points, first.classified
        stats: dict[int, FootprintStats] = {}
        peak, reread = 0, 0
        for g, group in enumerate(groups):
            if g == 0:
                assigner, first = first, None
            else:
                assigner = self._group_assigner(chosen, group, nbtree)
                # a stream with a classified file hands class 0 to the points of unclassified ones,
                # also in a group that reads only those
                assigner.classified = classified
                reread += self._restream(assigner, index)
            for k, fi in enumerate(group):
                tile, st = self._finish(chosen[fi], assigner, k, classes)
                stats[fi] = st
                if tile is not None:
                    yield tile
            peak = max(peak, assigner.peak_held)
            del assigner
        if wanted is None and stats and not any(st.n_candidates for st in stats.values()):
            self._no_point_near_any_footprint(files)
        rejected = [FootprintStats(r.id, r.index, None, "rejected", r.reason, r.message, None)
                    for r in self.footprint_set.rejected if wanted is None]
        all_stats = sorted(list(stats.values()) + rejected, key=lambda s: (s.index, s.id))
        self.pass_stats = PassStats(opts.group_points, tuple(len(g) for g in groups), peak, reread)
        self._summary = TilingSummary(self.crs, tuple(files), tuple(all_stats), selection,
                                      n_points, time.perf_counter() - t0,
                                      None if self.ground is None else self.ground.method)

    # -- groups ---------------------------------------------------------------------------------
    def held_estimate(self, footprints: list[Footprint]) -> np.ndarray:
        """Points a footprint will hold (its own and its ring's), estimated from the headers: the
        area it gathers from (the polygon grown by ``max(buffer_m, ground_ring_m)``: area +
        perimeter x reach + pi reach^2) times the point density (count / x-y box) of the files
        whose box holds its anchor."""
        opts = self.options
        if not footprints:
            return np.zeros(0)
        reach = max(opts.buffer_m, opts.ground_ring_m)
        polys = np.array([f.polygon for f in footprints], dtype=object)
        area = shapely.area(polys) + shapely.length(polys) * reach + math.pi * reach ** 2
        anchors = shapely.get_coordinates(shapely.point_on_surface(polys))  # Footprint.anchor_xy, vectorised
        density = np.zeros(len(footprints))
        for s in self.sources:
            if s.info.bounds is None or not s.info.count:
                continue
            x0, y0, x1, y1 = s.info.bounds
            inside = (anchors[:, 0] >= x0) & (anchors[:, 0] <= x1) & (anchors[:, 1] >= y0) & (anchors[:, 1] <= y1)
            density[inside] += s.info.count / max((x1 - x0) * (y1 - y0), 1.0)
        return area * density

    def _groups(self, chosen: list[Footprint], order: list[int]) -> list[list[int]]:
        """The pass's footprints (indices into ``chosen``, in yield ``order``) cut into groups of
        whole consecutive tiles whose estimated points (``held_estimate``) stay within
        ``group_points``; a tile that alone holds more is cut between its footprints (in order).
        ``group_points=0``: one group."""
        if not order:
            return []
        budget = self.options.group_points
        if budget <= 0:
            return [list(order)]
        est = self.held_estimate(chosen)
        groups: list[list[int]] = []
        cur: list[int] = []
        held = 0.0
        for _, run in itertools.groupby(order, key=lambda i: self.tile_of[chosen[i].id]):
            run = list(run)
            n = float(est[run].sum())
            if cur and held + n > budget:
                groups.append(cur)
                cur, held = [], 0.0
            if n <= budget:
                cur += run
                held += n
                continue
            for i in run:  # a tile beyond the budget on its own
                if cur and held + est[i] > budget:
                    groups.append(cur)
                    cur, held = [], 0.0
                cur.append(i)
                held += float(est[i])
        if cur:
            groups.append(cur)
        return groups

    def _group_assigner(self, chosen: list[Footprint], group: list[int], nbtree) -> PointAssigner:
        """The assigner of one group: its footprints, then (with ``buffer_m > 0``) the pass's other
        footprints whose polygons meet the group's bands, which gather nothing but keep their
        points out of the group's bands as in a pass over all footprints."""
        opts = self.options
        fps = [chosen[i] for i in group]
        if nbtree is not None and fps:
            bands = shapely.buffer(np.array([f.polygon for f in fps], dtype=object), opts.buffer_m)
            near = np.unique(nbtree.query(bands, predicate="intersects")[1])
            inside = set(group)
            fps += [chosen[int(i)] for i in near if int(i) not in inside]
        return PointAssigner(fps, opts.buffer_m, opts.ground_ring_m, opts.assign, n_collect=len(group))

    def _restream(self, assigner: PointAssigner, index: dict[int, "_BlockIndex"]) -> int:
        """Read again the blocks of the files whose boxes meet a gathering footprint's search box
        (file order, point order); returns the points read."""
        bounds = assigner.search_bounds
        if not len(bounds):
            return 0
        tree = shapely.STRtree(shapely.box(bounds[:, 0], bounds[:, 1], bounds[:, 2], bounds[:, 3]))
        n = 0
        for si, s in enumerate(self.sources):
            blk = index.get(si)
            if blk is None:
                continue
            ranges = blk.ranges(tree)
            for chunk in s.read_ranges(ranges, self.options.chunk_size, self.crs):
                assigner.add(chunk)
                n += len(chunk)
        return n
    @property
    def summary(self) -> TilingSummary:
        if self._summary is None:
            raise RuntimeError("TilingPlan.summary is available once iter_building_tiles() has been consumed")
        return self._summary

    def _ground_model(self, assigner: PointAssigner, raster: CloudRaster | None) -> GroundModel | None:
        """The terrain model the pass uses, or None for the per-footprint ring estimate."""
        opts = self.options
        if raster is None:
            return None
        has_ground = any(assigner.class_totals.get(c, 0) for c in opts.ground_classes)
        if opts.ground_model == "auto" and has_ground:
            return None
        method = "csf" if opts.ground_model == "auto" else opts.ground_model
        if method == "classes" and not has_ground:
            log.warning("ground_model=classes, but the cloud has no points of ground classes %s: using CSF",
                        opts.ground_classes)
            method = "csf"
        return ground_model(raster, method, min_height_m=opts.min_height_above_ground_m)

    def _stream(self, assigner: PointAssigner, chosen: list[Footprint], progress,
                raster: CloudRaster | None = None,
                index: dict[int, "_BlockIndex"] | None = None) -> tuple[list[FileStats], CloudRaster | None]:
        """Stream every file that reaches the footprints of ``chosen`` into the assigner (and the
        raster; in ``auto`` mode the raster is dropped at the first ground-class point: such a
        cloud keeps the ring estimate); with ``index``, note the x/y box of every block of points
        read (file position -> ``_BlockIndex``) for the later groups."""
        opts = self.options
        reach = max(opts.buffer_m, opts.ground_ring_m)
        area = (shapely.box(*shapely.total_bounds([f.polygon for f in chosen])).buffer(reach)
                if chosen else None)
        total = sum(s.info.count for s in self.sources)
        done, files = 0, []
        for si, s in enumerate(self.sources):
            read = dropped = 0
            skip = area is None or s.info.bounds is None or not shapely.box(*s.info.bounds).intersects(area)
            if not skip:
                blocks = _BlockIndex() if index is not None else None
                for chunk in s.iter_chunks(opts.chunk_size, self.crs):
                    assigner.add(chunk)
                    if blocks is not None:
                        blocks.add(chunk)
                    if raster is not None:
                        if (opts.ground_model == "auto" and chunk.classification is not None
                                and np.isin(chunk.classification, opts.ground_classes).any()):
                            raster = None
                        else:
                            raster.add(chunk, opts.classes or AUTO_BUILDING_CLASSES, opts.ground_classes)
                    read += len(chunk)
                    dropped += chunk.n_nonfinite_dropped
                    if progress is not None:
                        progress(done + read + dropped, total)
                if blocks is not None:
                    index[si] = blocks.close()
            done += s.info.count
            if dropped:
                log.warning("%s: dropped %d point(s) with NaN/inf coordinates", s.path, dropped)
            files.append(FileStats(s.path, s.info.format, s.info.count, read, dropped, crs_name(s.info.crs),
                                   s.conversion))
        return files, raster

    def _resolve_classes(self, assigner: PointAssigner) -> tuple[tuple[int, ...], str]:
        opts = self.options
        height = f"height>{opts.min_height_above_ground_m:g}m above ground"
        if opts.classes is None:
            found = [c for c in AUTO_BUILDING_CLASSES if assigner.class_totals.get(c, 0) > 0]
            if assigner.classified and found:
                return tuple(found), "auto: classes=" + ",".join(map(str, found))
            return (), f"auto: no building class in the cloud, {height}"
        if opts.classes and not assigner.classified:
            log.warning("classes=%s asked for, but the cloud has no classification: using %s", opts.classes, height)
            return (), f"unclassified cloud, {height}"
        if not opts.classes:
            return (), height
        return opts.classes, "classes=" + ",".join(map(str, opts.classes))

    def _finish(self, f: Footprint, assigner: PointAssigner, fi: int, classes):
        opts = self.options
        pts = assigner.take(fi)
        extent = self.extent_of(f)
        key = self.tile_of[f.id]
        model = self.ground
        if model is not None and pts.xyz.shape[0]:
            ground = estimate_ground_dtm(f.polygon, model, opts.ground_ring_m)
        else:
            ground = estimate_ground(pts, opts.ground_classes, opts.ground_percentile, opts.min_ground_points)
        mask, rule = select_building_points(pts, ground, classes, opts.min_height_above_ground_m, model,
                                            opts.vegetation)
        n_sel = int(np.count_nonzero(mask))
        note = rejected_note = None
        if classes and pts.classification is not None and n_sel < max(opts.min_points, 1):
            fb_mask, fb_note, plausible = unclassified_fallback(pts, ground, classes, opts.min_height_above_ground_m,
                                                                f.area_m2, model, opts.vegetation)
            if plausible and int(np.count_nonzero(fb_mask)) > n_sel:
                mask, note = fb_mask, fb_note
                rule = f"fallback: unclassified points, {fb_note.split('(')[-1].rstrip(')')}"
                n_sel = int(np.count_nonzero(mask))
            elif np.count_nonzero(fb_mask):
                rejected_note = fb_note
        base = dict(id=f.id, index=f.index, tile=key, extent=extent, n_points=n_sel,
                    n_candidates=int(pts.xyz.shape[0]), ground_z=ground.z, ground_method=ground.method,
                    n_files=pts.n_files, note=note)
        if pts.xyz.shape[0] == 0 or n_sel == 0:
            reason = "outside_cloud" if extent == "outside" else "no_points"
            msg = ("the footprint lies outside the point cloud" if extent == "outside"
                   else f"no points selected inside the footprint ({pts.xyz.shape[0]} candidates, rule {rule})"
                   + (f"; {rejected_note}" if rejected_note else _hint_unclassified(pts, classes)))
            return None, FootprintStats(status="no_points", reason=reason, message=msg, **base)
        if n_sel < max(opts.min_points, 1):
            return None, FootprintStats(status="too_few_points", reason="too_few_points",
                                        message=f"{n_sel} points < min_points={opts.min_points}"
                                        + (f" ({note or rejected_note})" if note or rejected_note
                                           else _hint_unclassified(pts, classes)), **base)
        xyz = pts.xyz[mask]
        cls = pts.classification[mask] if pts.classification is not None else None
        gz = ground.z if math.isfinite(ground.z) else float(xyz[:, 2].min())
        origin = np.array([*f.anchor_xy, gz], dtype=np.float64)
        counts = ()
        if cls is not None:
            v, c = np.unique(cls, return_counts=True)
            counts = tuple(zip(v.tolist(), c.tolist()))
        st = TileStats(n_points=n_sel, class_counts=counts, density_per_m2=n_sel / max(f.area_m2, 1e-9),
                       n_candidates=int(pts.xyz.shape[0]), n_files=pts.n_files, extent=extent, selection=rule,
                       z_min=float(xyz[:, 2].min()), z_max=float(xyz[:, 2].max()), note=note)
        tile = BuildingTile(footprint=f, tile=key, origin=origin, xyz_local=(xyz - origin).astype(np.float32),
                            classification=cls, ground=ground, stats=st, crs=self.crs)
        return tile, FootprintStats(status="ok", reason=None, message=None, **base)


def _hint_unclassified(pts, classes) -> str:
    """A hint for a footprint the class rule left empty although it holds other points."""
    if not classes or pts.classification is None or not pts.xyz.shape[0]:
        return ""
    v, c = np.unique(pts.classification, return_counts=True)
    held = ", ".join(f"class {int(a)}: {int(b)}" for a, b in zip(v, c))
    return f"; the footprint holds {held}: --classes none selects by height above ground"


def tile_key(xy: tuple[float, float], tile_size_m: float) -> TileKey:
    """The grid tile (column, row) holding point ``xy``; the grid is anchored at the CRS origin."""
    return (int(math.floor(xy[0] / tile_size_m)), int(math.floor(xy[1] / tile_size_m)))


def _check_finite_points(sources: list[PointSource]) -> None:
    """A file whose every point has a NaN/inf coordinate, or a cloud without any point, cannot be
    processed: a fatal input error naming the file, before any work."""
    from .errors import PointFileError

    for s in sources:
        if s.info.count and s.info.bounds is None:
            raise PointFileError(f"{s.path}: none of its {s.info.count} points has finite x, y and z coordinates "
                                 "(NaN or inf in every point)", s.path)
    if not any(s.info.count for s in sources):
        names = ", ".join(os.path.basename(s.path) for s in sources)
        raise PointFileError(f"the point files hold no points ({names})", sources[0].path)


COVERAGE_GAP_M = 1.0  # file extents closer than twice this merge into one covered area


def _coverage(infos: list[SourceInfo]):
    """The area the cloud covers: the union of the files' x/y boxes.

    Adjacent tiles are usually cut a few millimetres apart (Delft: 84999.999 | 85000.001), so the
    union is closed morphologically (grown, then shrunk by ``COVERAGE_GAP_M``, mitred joins keep
    the corners): such slivers vanish without the coverage growing outward.
    """
    boxes = [shapely.box(*i.bounds) for i in infos if i.bounds is not None]
    if not boxes:
        return None
    grown = shapely.union_all([b.buffer(COVERAGE_GAP_M, join_style="mitre") for b in boxes])
    return grown.buffer(-COVERAGE_GAP_M, join_style="mitre")


def iter_building_tiles(point_paths, footprints_path, options: TilingOptions | None = None, *,
                        tiles: Iterable[TileKey] | None = None) -> Iterator[BuildingTile]:
    """Convenience: ``TilingPlan.prepare(...).iter_building_tiles(tiles)``.

    Errors in the inputs are raised when the generator is first advanced; use ``TilingPlan``
    directly to check inputs eagerly and to read the summary afterwards.
    """
    plan = TilingPlan.prepare(point_paths, footprints_path, options)
    yield from plan.iter_building_tiles(tiles)


def tile_buildings(point_paths, footprints_path, options: TilingOptions | None = None, *,
                   tiles: Iterable[TileKey] | None = None) -> tuple[list[BuildingTile], TilingSummary]:
    """All tiles as a list plus the summary (for tests and small jobs)."""
    plan = TilingPlan.prepare(point_paths, footprints_path, options)
    out = list(plan.iter_building_tiles(tiles))
    return out, plan.summary
