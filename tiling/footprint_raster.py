"""A raster of footprint ids: exact point-in-footprint assignment by lookup, vectorised per chunk.

The footprints' search areas are laid on one grid of square cells (``BASE_CELL_M``, coarser when
the area is large). For every footprint and each of its membership geometries (the polygon, its
buffer band, its ground ring) every cell of the footprint's window gets a state:

- ``OUT``: the cell (closed, grown by a safety margin) is wholly outside the geometry;
- ``IN``: wholly inside its interior;
- ``EDGE``: the geometry's boundary passes through the cell grown by a margin (1/8 cell).

A point in an ``IN`` or ``OUT`` cell is assigned by lookup. A point in an ``EDGE`` cell is tested
exactly with ``shapely.contains_xy`` on the prepared geometry, the test the plain path
(``assign.PointAssigner(..., method="exact")``) runs on every point, so a point on an edge or a
vertex gets the same answer either way. Why a non-``EDGE`` cell is safe to look up: the boundary
cells are marked by walking every edge of every ring across the grid lines (each crossing marks the
cells on both sides, and those within the margin along the line; each end the cells within the
margin), so the boundary comes nowhere near an unmarked cell grown by the margin, which is far
beyond the rounding of ``floor((x - x0) / cell)``: every point looked up in it lies in that grown
cell, on the same side of the boundary as its centre. The centre's side comes from a scanline
(crossing parity along the row of centres), half a cell from any crossing.

Like the plain path, membership is clipped to the footprint's search box (the plain path tests
only the points inside it): the exact test checks the box too, and a geometry that reaches out of
its box, is not a (Multi)Polygon or is not valid is marked ``EDGE`` throughout: exact tests for
all its points, never a guess.

Memory: one state byte per window cell and layer while it is built, then one entry (footprint id,
state per layer) per cell a footprint's layers touch, and a dense table of the grid's cells
(``MAX_GRID_CELLS``; the cell grows for larger areas, which only moves more points to exact tests).
"""
from __future__ import annotations

import numpy as np
import shapely

OUT, IN, EDGE = 0, 1, 2
BASE_CELL_M = 0.5
MAX_WINDOW_CELLS = 12_000_000  # sum over footprints of their window cells (one state byte per layer)
MAX_GRID_CELLS = 8_000_000  # the dense cell -> entries table (int64 per cell)
PAD = 2  # cells of margin around each footprint's bbox (a mark may sit one cell out of it)
EPS_CELLS = 0.125  # safety margin of the boundary cells, in cells: far beyond any rounding of the lookup


class FootprintRaster:
    """Per-cell lists of (footprint, state per layer) over the footprints' search areas.

    ``layers``: a list of object arrays (one geometry per footprint, or None for a layer that is
    absent), e.g. [core, band, ring]; ``search_bounds``: (F, 4) boxes that hold every layer of
    each footprint.
    """

    def __init__(self, layers: list[np.ndarray | None], search_bounds: np.ndarray,
                 base_cell_m: float | None = None):
        self.layers = layers
        b = np.asarray(search_bounds, dtype=np.float64).reshape(-1, 4)
        self.bounds = b
        self.n_footprints = b.shape[0]
        if self.n_footprints == 0:
            raise ValueError("FootprintRaster needs at least one footprint")
        if not np.isfinite(b).all():
            raise ValueError("FootprintRaster: footprint bounds must be finite")
        self.cell = _choose_cell(b, BASE_CELL_M if base_cell_m is None else base_cell_m)
        c = self.cell
        self.x0 = float(b[:, 0].min()) - (PAD + 1) * c
        self.y0 = float(b[:, 1].min()) - (PAD + 1) * c
        i0 = np.floor((b[:, 0] - self.x0) / c).astype(np.int64) - PAD
        j0 = np.floor((b[:, 1] - self.y0) / c).astype(np.int64) - PAD
        i1 = np.floor((b[:, 2] - self.x0) / c).astype(np.int64) + PAD
        j1 = np.floor((b[:, 3] - self.y0) / c).astype(np.int64) + PAD
        self.nx, self.ny = int(i1.max()) + PAD + 1, int(j1.max()) + PAD + 1
        win = _Windows(i0, j0, i1 - i0 + 1, j1 - j0 + 1)
        states = [None if L is None else _layer_states(L, b, win, self.x0, self.y0, c) for L in layers]
        present = [s for s in states if s is not None]
        any_state = np.zeros(win.size, bool)
        for s in present:
            any_state |= s != OUT
        pos = np.flatnonzero(any_state)
        fi, r, col = win.locate(pos)
        keys = (win.j0[fi] + r) * self.nx + (win.i0[fi] + col)
        order = np.argsort(keys, kind="stable")
        keys = keys[order]
        self.entry_fi = fi[order].astype(np.int32)
        # narrow copy for grouping sorts (numpy sorts 16-bit integers stably by radix)
        self.entry_group = self.entry_fi.astype(np.uint16) if self.n_footprints <= 65536 else self.entry_fi
        self.entry_state = [None if s is None else s[pos][order] for s in states]
        ncell = self.nx * self.ny
        counts = np.bincount(keys, minlength=ncell)
        # cell k's entries are entry_*[start[k]:start[k + 1]]; cell ``ncell`` (outside the grid) has none
        self.start = np.zeros(ncell + 2, np.int64)
        np.cumsum(counts, out=self.start[1:ncell + 1])
        self.start[ncell + 1] = self.start[ncell]
        self.n_edge_cells = [0 if s is None else int(np.count_nonzero(s == EDGE)) for s in states]
        self.n_window_cells = win.size

    def lookup(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(point index, entry index) pairs of the points' cells, point indices ascending."""
        inv = 1.0 / self.cell
        fx = (x - self.x0) * inv
        fy = (y - self.y0) * inv
        ok = (fx >= 0) & (fx < self.nx) & (fy >= 0) & (fy < self.ny)
        np.clip(fx, -1.0, self.nx, out=fx)  # far-away points: no overflow in the cast
        np.clip(fy, -1.0, self.ny, out=fy)
        key = fy.astype(np.int64) * self.nx + fx.astype(np.int64)  # truncation is floor where ok
        key[~ok] = self.nx * self.ny
        first = self.start[key]
        cnt = self.start[key + 1] - first
        sel = np.flatnonzero(cnt)
        if sel.size == 0:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        cs = cnt[sel]
        ends = np.cumsum(cs)
        pidx = np.repeat(sel, cs)
        entry = np.arange(int(ends[-1]), dtype=np.int64) + np.repeat(first[sel] - (ends - cs), cs)
        return pidx, entry

    def resolve(self, layer: int, entry: np.ndarray, pidx: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Membership of the looked-up pairs in layer ``layer``: lookup, exact test on EDGE cells."""
        state = self.entry_state[layer][entry]
        inside = state == IN
        edge = np.flatnonzero(state == EDGE)
        if edge.size:
            # one vectorised call over (geometry, point) pairs; shapely uses each prepared geometry
            fi = self.entry_fi[entry[edge]]
            p = pidx[edge]
            px, py = x[p], y[p]
            b = self.bounds[fi]
            inside[edge] = (shapely.contains_xy(self.layers[layer][fi], px, py)
                            & (px >= b[:, 0]) & (px <= b[:, 2]) & (py >= b[:, 1]) & (py <= b[:, 3]))
        return inside


class _Windows:
    """Each footprint's window of cells (global column/row of its first cell, size), laid out flat,
    row after row, window after window."""

    def __init__(self, i0, j0, ni, nj):
        self.i0, self.j0, self.ni, self.nj = i0, j0, ni, nj
        sizes = ni * nj
        self.off = np.concatenate([[0], np.cumsum(sizes)])
        self.size = int(self.off[-1])
        self._row_ni = np.repeat(ni, nj)  # width of every row, rows in flat order
        self._row_last = np.cumsum(self._row_ni) - 1  # flat position of every row's last cell

    def row_parity(self, toggles: np.ndarray) -> np.ndarray:
        """Parity of the toggles at or left of each cell within its row (rows are contiguous)."""
        run = np.cumsum(toggles, dtype=np.int32)
        before = np.empty(self._row_last.size, np.int32)
        before[0] = 0
        before[1:] = run[self._row_last[:-1]]
        run -= np.repeat(before, self._row_ni)
        return (run & 1).astype(bool)

    def flat(self, fi, col, row):
        """Flat positions of (window-local) columns/rows, clipped into the window."""
        col = np.clip(col, 0, self.ni[fi] - 1)
        row = np.clip(row, 0, self.nj[fi] - 1)
        return self.off[fi] + row * self.ni[fi] + col

    def locate(self, pos):
        fi = np.searchsorted(self.off, pos, side="right") - 1
        local = pos - self.off[fi]
        return fi, local // self.ni[fi], local % self.ni[fi]


def _choose_cell(b: np.ndarray, base: float) -> float:
    """The base cell, or a coarser one where the windows or the grid would exceed their caps."""
    w, h = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    gw, gh = float(b[:, 2].max() - b[:, 0].min()), float(b[:, 3].max() - b[:, 1].min())
    c = base
    for _ in range(64):
        n_win = float(np.sum((w / c + 2 * PAD + 2) * (h / c + 2 * PAD + 2)))
        n_grid = (gw / c + 4 * PAD + 4) * (gh / c + 4 * PAD + 4)
        if n_win <= MAX_WINDOW_CELLS and n_grid <= MAX_GRID_CELLS:
            return c
        c *= 1.25
    return c


def _layer_states(geoms: np.ndarray, boxes: np.ndarray, win: _Windows, x0: float, y0: float,
                  c: float) -> np.ndarray:
    """State (OUT/IN/EDGE) of every window cell for one layer, flat in ``win``'s layout."""
    state = np.zeros(win.size, np.uint8)
    kind = shapely.get_type_id(geoms)
    empty = shapely.is_empty(geoms)
    # Polygon / MultiPolygon, valid, inside its footprint's search box (the exact test clips to it)
    gb = shapely.bounds(geoms)
    inbox = (gb[:, 0] >= boxes[:, 0]) & (gb[:, 1] >= boxes[:, 1]) & (gb[:, 2] <= boxes[:, 2]) & (gb[:, 3] <= boxes[:, 3])
    ok = np.isin(kind, (3, 6)) & ~empty & inbox & shapely.is_valid(geoms)
    odd = np.flatnonzero(~ok & ~empty)
    for fi in odd:  # every cell is tested exactly
        state[win.off[fi]:win.off[fi + 1]] = EDGE
    good = np.flatnonzero(ok)
    if good.size == 0:
        return state
    parts, part_of = shapely.get_parts(geoms[good], return_index=True)
    rings, ring_of = shapely.get_rings(parts, return_index=True)
    coords, coord_of = shapely.get_coordinates(rings, return_index=True)
    owner = good[part_of[ring_of[coord_of]]]  # footprint of every coordinate
    same = coord_of[1:] == coord_of[:-1]  # consecutive coordinates of one ring: an edge
    ax, ay = coords[:-1][same, 0], coords[:-1][same, 1]
    bx, by = coords[1:][same, 0], coords[1:][same, 1]
    fe = owner[:-1][same]
    state[_scanline_parity(ax, ay, bx, by, fe, win, x0, y0, c)] = IN
    state[_edge_cells(ax, ay, bx, by, fe, win, x0, y0, c)] = EDGE
    return state


def _scanline_parity(ax, ay, bx, by, fe, win: _Windows, x0, y0, c) -> np.ndarray:
    """Boolean over the flat cells: odd number of edge crossings left of the cell centre (the
    half-open rule ``min(ay, by) <= yc < max(ay, by)`` along the row of centres)."""
    lo, hi = np.minimum(ay, by), np.maximum(ay, by)
    # candidate rows (window-local), one row of margin each way, then the exact rule filters
    r0 = np.floor((lo - y0) / c - 0.5).astype(np.int64) - win.j0[fe] - 1
    r1 = np.floor((hi - y0) / c - 0.5).astype(np.int64) - win.j0[fe] + 1
    r0 = np.maximum(r0, 0)
    r1 = np.minimum(r1, win.nj[fe] - 1)
    n = np.maximum(r1 - r0 + 1, 0)
    e = np.repeat(np.arange(fe.size), n)
    row = np.arange(int(n.sum()), dtype=np.int64) - np.repeat(np.cumsum(n) - n, n) + np.repeat(r0, n)
    f = fe[e]
    yc = y0 + (win.j0[f] + row + 0.5) * c
    cross = (lo[e] <= yc) & (yc < hi[e])
    e, row, f, yc = e[cross], row[cross], f[cross], yc[cross]
    xs = ax[e] + (yc - ay[e]) * (bx[e] - ax[e]) / (by[e] - ay[e])
    # the crossing flips every centre right of it: first such column (global), made window-local
    col = np.floor((xs - x0) / c - 0.5).astype(np.int64) + 1 - win.i0[f]
    beyond = col >= win.ni[f]
    col, row, f = np.maximum(col[~beyond], 0), row[~beyond], f[~beyond]
    return win.row_parity(np.bincount(win.off[f] + row * win.ni[f] + col, minlength=win.size))


def _edge_cells(ax, ay, bx, by, fe, win: _Windows, x0, y0, c) -> np.ndarray:
    """Boolean over the flat cells: those whose box, grown by ``EPS_CELLS`` of a cell, meets an
    edge. Every cell an edge passes through is entered across a grid line or holds one of its
    ends; each crossing marks the cells on both sides of the line, and the cells within the
    margin of the crossing (or of the end) along the line."""
    eps = EPS_CELLS * c
    mark = np.zeros(win.size, bool)
    for px, py in ((ax, ay), (bx, by)):
        for dx in (-eps, eps):
            for dy in (-eps, eps):
                mark[_cells_of(px + dx, py + dy, fe, win, x0, y0, c)] = True
    for swap in (False, True):  # crossings of vertical grid lines, then of horizontal ones
        px, py, qx, qy = (ay, ax, by, bx) if swap else (ax, ay, bx, by)
        o0, o1 = (y0, x0) if swap else (x0, y0)
        lo, hi = np.minimum(px, qx), np.maximum(px, qx)
        k0 = np.ceil((lo - o0) / c).astype(np.int64)
        k1 = np.floor((hi - o0) / c).astype(np.int64)
        n = np.where(px != qx, np.maximum(k1 - k0 + 1, 0), 0)
        e = np.repeat(np.arange(fe.size), n)
        k = np.arange(int(n.sum()), dtype=np.int64) - np.repeat(np.cumsum(n) - n, n) + np.repeat(k0, n)
        t = (o0 + k * c - px[e]) / (qx[e] - px[e])
        other = py[e] + t * (qy[e] - py[e])
        f = fe[e]
        for d in (-eps, eps):
            m = np.floor((other + d - o1) / c).astype(np.int64)
            for side in (k - 1, k):
                gx, gy = (m, side) if swap else (side, m)
                mark[win.flat(f, gx - win.i0[f], gy - win.j0[f])] = True
    return mark


def _cells_of(x, y, fe, win: _Windows, x0, y0, c) -> np.ndarray:
    gx = np.floor((x - x0) / c).astype(np.int64)
    gy = np.floor((y - y0) / c).astype(np.int64)
    return win.flat(fe, gx - win.i0[fe], gy - win.j0[fe])
