"""The raster assignment (fast path) gives exactly the points of the plain path (shapely on every point).

Point for point: the same points, in the same order, for every footprint, its ground ring and its
buffer band; on synthetic footprints built to be awkward (concave, holes, touching neighbours,
overlaps, edges on the raster's cell lines, points exactly on edges and vertices) and on Delft.
Equal tiles mean the model is handed equal inputs, so it writes the same programs.
"""
import numpy as np
import pytest
import shapely

from arcpro_geo.tiling import TilingConfigError, TilingOptions, TilingPlan, tile_buildings
from arcpro_geo.tiling.assign import PointAssigner
from arcpro_geo.tiling.footprint_raster import EDGE, FootprintRaster
from arcpro_geo.tiling.types import Footprint, PointChunk

from needs import needs_shared, shared_path

DELFT_LAZ = [shared_path("delft/ahn3_cropped_1.laz"), shared_path("delft/ahn3_cropped_2.laz")]
DELFT_FP = shared_path("delft/bgt_pand.sqlite")
RD = "EPSG:28992"


def _polygons() -> list[shapely.Polygon]:
    P = shapely.Polygon
    return [
        P([(0, 0), (10, 0), (10, 8), (0, 8)]),  # edges on the cell lines (coordinates on 0.5 m multiples)
        P([(10, 0), (18, 0), (18, 8), (10, 8)]),  # touches the first along x = 10
        P([(20, 0), (32, 0), (32, 12), (28, 12), (28, 4), (24, 4), (24, 12), (20, 12)]),  # concave U
        P([(0, 12), (14, 12), (14, 26), (0, 26)], [[(4, 16), (10, 16), (10, 22), (4, 22)]]),  # courtyard
        P([(16.3, 14.1), (27.77, 17.9), (23.05, 27.3), (17.2, 24.01)]),  # slanted edges off the grid
        P([(25, 20), (31, 20), (31, 26), (25, 26)]),  # overlaps the slanted one
        P([(33.1, 2.2), (33.4, 2.2), (33.4, 2.45), (33.1, 2.45)]),  # smaller than a cell
        P([(40, 0), (50, 5), (40, 10), (44, 5)]),  # arrowhead: a reflex vertex
    ]


def _footprints() -> list[Footprint]:
    return [Footprint(f"f{i}", p, None, i) for i, p in enumerate(_polygons())]


def _awkward_points(polys, buffer_m: float, ring_m: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Random points, the vertices of every footprint, band and ring, points on their edges, on the
    cell lines and at the cell corners."""
    rng = np.random.default_rng(seed)
    xy = [rng.uniform([-6, -6], [56, 32], size=(60_000, 2))]
    geoms = list(polys)
    for p in polys:
        if buffer_m > 0:
            geoms.append(p.buffer(buffer_m))
        if ring_m > 0:
            geoms.append(p.buffer(ring_m).difference(p))
    for g in geoms:
        c = shapely.get_coordinates(g)
        xy.append(c)
        for t in (0.5, 0.25, 1 / 3):  # on the edges (exactly, for the axis-parallel ones)
            xy.append(c[:-1] + t * (c[1:] - c[:-1]))
    gx, gy = np.meshgrid(np.arange(-6, 56, 0.25), np.arange(-6, 32, 0.25))  # cell lines and corners
    xy.append(np.column_stack([gx.ravel(), gy.ravel()]))
    xy = np.concatenate(xy)
    order = rng.permutation(len(xy))
    return xy[order, 0].copy(), xy[order, 1].copy()


def _chunks(x, y, n_chunks: int, source: str = "synthetic") -> list[PointChunk]:
    z = np.arange(x.size, dtype=np.float64)  # z = the point's number: order and identity in one
    cls = (np.arange(x.size) % 7).astype(np.uint8)
    out = []
    for part in np.array_split(np.arange(x.size), n_chunks):
        out.append(PointChunk(x=x[part], y=y[part], z=z[part], classification=cls[part], crs=None,
                              source=source, offset=int(part[0])))
    return out


def _assign(footprints, chunks, buffer_m, ring_m, method):
    a = PointAssigner(footprints, buffer_m, ring_m, method)
    for c in chunks:
        a.add(c)
    return a, [a.take(i) for i in range(len(footprints))]


def _same(a, b) -> bool:
    def eq(u, v):
        return (u is None and v is None) or (u is not None and v is not None and np.array_equal(u, v))
    return (np.array_equal(a.xyz, b.xyz) and eq(a.classification, b.classification)
            and np.array_equal(a.ring_z, b.ring_z) and eq(a.ring_classification, b.ring_classification)
            and a.n_files == b.n_files)


@pytest.mark.parametrize("buffer_m,ring_m", [(0.0, 3.0), (0.7, 3.0), (1.0, 0.0), (0.0, 0.0), (3.0, 2.0)])
def test_raster_equals_exact_on_awkward_footprints(buffer_m, ring_m):
    fps = _footprints()
    x, y = _awkward_points([f.polygon for f in fps], buffer_m, ring_m)
    chunks = _chunks(x, y, 3)
    exact_a, exact = _assign(fps, chunks, buffer_m, ring_m, "exact")
    fast_a, fast = _assign(fps, chunks, buffer_m, ring_m, "raster")
    assert fast_a._raster is not None and exact_a._raster is None
    for f, e, r in zip(fps, exact, fast):
        assert _same(e, r), f.id
    assert fast_a.class_totals == exact_a.class_totals and fast_a.n_points == exact_a.n_points
    # the test means something: points on edges and vertices were there, and were kept or not
    n_on_edge = sum(int(np.count_nonzero(shapely.touches(f.polygon, shapely.points(x, y)))) for f in fps)
    assert n_on_edge > 1000
    assert sum(len(e.xyz) for e in exact) > 10_000
    if ring_m > 0:
        assert sum(len(e.ring_z) for e in exact) > 10_000


def test_chunking_does_not_change_the_raster_path():
    fps = _footprints()
    x, y = _awkward_points([f.polygon for f in fps], 0.5, 3.0, seed=3)
    _, one = _assign(fps, _chunks(x, y, 1), 0.5, 3.0, "raster")
    _, many = _assign(fps, _chunks(x, y, 17), 0.5, 3.0, "raster")
    assert all(_same(a, b) for a, b in zip(one, many))


@pytest.mark.parametrize("cell", [0.5, 0.37, 2.0])
def test_raster_layers_equal_contains_xy(cell):
    """Every layer's lookup + edge tests equal shapely.contains_xy (clipped to the search box)."""
    polys = np.array(_polygons(), dtype=object)
    ring = shapely.difference(shapely.buffer(polys, 2.0), polys)
    search = shapely.buffer(polys, 2.0)
    bounds = shapely.bounds(search)
    for g in (polys, ring):
        shapely.prepare(g)
    r = FootprintRaster([polys, None, ring], bounds, base_cell_m=cell)
    x, y = _awkward_points(list(polys), 0.0, 2.0, seed=1)
    pidx, entry = r.lookup(x, y)
    for layer, geoms in ((0, polys), (2, ring)):
        got = r.resolve(layer, entry, pidx, x, y)
        fi = r.entry_fi[entry]
        for k, g in enumerate(geoms):
            b = bounds[k]
            want = np.flatnonzero(shapely.contains_xy(g, x, y) & (x >= b[0]) & (x <= b[2]) & (y >= b[1]) & (y <= b[3]))
            mine = pidx[(fi == k) & got]
            assert np.array_equal(np.sort(mine), want), (layer, k)
    # most cells are decided by lookup alone
    assert r.n_edge_cells[0] < 0.5 * r.n_window_cells


def test_invalid_geometry_is_tested_exactly_everywhere():
    bowtie = shapely.Polygon([(0, 0), (4, 4), (4, 0), (0, 4)])  # self-intersecting
    square = shapely.box(10, 0, 14, 4)
    geoms = np.array([bowtie, square], dtype=object)
    r = FootprintRaster([geoms], shapely.bounds(geoms))
    n0 = int(r.entry_state[0][r.entry_fi == 0].size)
    assert n0 > 0 and (r.entry_state[0][r.entry_fi == 0] == EDGE).all()
    x, y = np.random.default_rng(2).uniform(-1, 15, size=(2, 5000))
    pidx, entry = r.lookup(x, y)
    got = r.resolve(0, entry, pidx, x, y)
    fi = r.entry_fi[entry]
    for k, g in enumerate(geoms):
        b = shapely.bounds(g)
        want = np.flatnonzero(shapely.contains_xy(g, x, y) & (x >= b[0]) & (x <= b[2]) & (y >= b[1]) & (y <= b[3]))
        assert np.array_equal(np.sort(pidx[(fi == k) & got]), want)


def test_assign_option_is_checked():
    with pytest.raises(TilingConfigError, match="assign must be"):
        TilingOptions(assign="fast")
    with pytest.raises(ValueError, match="method must be"):
        PointAssigner(_footprints(), 0.0, 3.0, "quick")


@needs_shared("delft")
@pytest.mark.parametrize("buffer_m", [0.0, 1.0])
def test_raster_equals_exact_on_delft(buffer_m):
    plan = TilingPlan.prepare(DELFT_LAZ, DELFT_FP, TilingOptions(points_crs=RD, buffer_m=buffer_m))
    chunks = [c for s in plan.sources for c in s.iter_chunks(300_000, plan.crs)]
    fps = list(plan.footprints)
    _, exact = _assign(fps, chunks, buffer_m, plan.options.ground_ring_m, "exact")
    _, fast = _assign(fps, chunks, buffer_m, plan.options.ground_ring_m, "raster")
    assert all(_same(e, r) for e, r in zip(exact, fast))
    assert sum(len(e.xyz) for e in exact) > 50_000 and sum(len(e.ring_z) for e in exact) > 100_000


@needs_shared("delft")
def test_delft_tiles_equal_between_paths():
    """Whole tiling passes: the same tiles (points, classes, ground, stats) either way."""
    a, sa = tile_buildings(DELFT_LAZ, DELFT_FP, TilingOptions(points_crs=RD, assign="exact"))
    b, sb = tile_buildings(DELFT_LAZ, DELFT_FP, TilingOptions(points_crs=RD))
    assert [t.id for t in a] == [t.id for t in b] and len(a) == 160
    for ta, tb in zip(a, b):
        assert np.array_equal(ta.xyz_local, tb.xyz_local) and np.array_equal(ta.classification, tb.classification)
        assert np.array_equal(ta.origin, tb.origin) and ta.ground == tb.ground and ta.stats == tb.stats
    assert [(s.id, s.status, s.n_points, s.n_candidates) for s in sa.footprints] == \
        [(s.id, s.status, s.n_points, s.n_candidates) for s in sb.footprints]


@pytest.mark.parametrize("point_format,version", [(7, "1.4"), (6, "1.4"), (3, "1.2")])
def test_las_reader_decodes_only_the_needed_layers_with_the_same_chunks(tmp_path, point_format, version):
    """The reader asks lazrs for x/y/returns, z, classification, intensity and RGB only; every chunk
    field equals a full decode of the file (LAS 1.4 layered formats and a LAS 1.2 one)."""
    import laspy

    from arcpro_geo.tiling.points import LasSource

    n = 30_000
    rng = np.random.default_rng(point_format)
    h = laspy.LasHeader(point_format=point_format, version=version)
    h.scales, h.offsets = [0.001] * 3, [85000, 446000, 0]
    las = laspy.LasData(h)
    las.x, las.y = 85000 + rng.uniform(0, 200, n), 446000 + rng.uniform(0, 200, n)
    las.z = rng.uniform(-2, 30, n)
    las.classification = rng.integers(0, 10 if point_format >= 6 else 31, n).astype(np.uint8)
    las.intensity = rng.integers(0, 65535, n).astype(np.uint16)
    las.return_number = rng.integers(1, 4, n)
    las.number_of_returns = np.maximum(las.return_number, rng.integers(1, 4, n))
    las.gps_time = np.sort(rng.uniform(0, 1e5, n))
    las.point_source_id = rng.integers(0, 500, n)
    las.user_data = rng.integers(0, 255, n)
    if "red" in las.point_format.dimension_names:
        las.red, las.green, las.blue = (rng.integers(0, 65535, n) for _ in range(3))
    path = tmp_path / f"f{point_format}.laz"
    las.write(path)
    full = laspy.read(path)
    src = LasSource(str(path), "drop")
    chunks = list(src.iter_chunks(7_000, None))
    assert sum(len(c) for c in chunks) == n and len(chunks) == 5
    cat = {k: np.concatenate([getattr(c, k) for c in chunks]) for k in
           ("x", "y", "z", "classification", "intensity", "return_number", "number_of_returns")}
    assert np.array_equal(cat["x"], np.asarray(full.x)) and np.array_equal(cat["y"], np.asarray(full.y))
    assert np.array_equal(cat["z"], np.asarray(full.z))
    for k in ("classification", "intensity", "return_number", "number_of_returns"):
        assert np.array_equal(cat[k], np.asarray(full[k])), k
    if "red" in las.point_format.dimension_names:
        rgb = np.concatenate([c.rgb for c in chunks])
        assert np.array_equal(rgb, np.column_stack([full.red, full.green, full.blue]))
    else:
        assert all(c.rgb is None for c in chunks)


def test_far_away_points_are_outside_without_overflow():
    import warnings

    polys = np.array([shapely.box(0, 0, 4, 4)], dtype=object)
    r = FootprintRaster([polys], shapely.bounds(polys))
    x = np.array([2.0, -1e300, 1e300, 2.0, 1e18])
    y = np.array([2.0, 2.0, 2.0, -1e300, 1e18])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pidx, entry = r.lookup(x, y)
    assert pidx.tolist() == [0] and r.resolve(0, entry, pidx, x, y).tolist() == [True]
