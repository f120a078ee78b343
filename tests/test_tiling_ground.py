"""Clouds without classes: the CSF terrain model and vegetation removal (Delft and the demo city
with their classes removed), and the per-footprint fallback for unclassified building points."""

import numpy as np
import shapely
import pytest

from arcpro_geo.tiling import TilingOptions, tile_buildings

from needs import needs_shared, shared_path

laspy = pytest.importorskip("laspy")

DELFT_LAZ = [shared_path("delft/ahn3_cropped_1.laz"), shared_path("delft/ahn3_cropped_2.laz")]
DELFT_FP = shared_path("delft/bgt_pand.sqlite")
RD = "EPSG:28992"


def strip_classes(src, dst, keep=None):
    """A copy of a LAS/LAZ file with every class set to 0 (or, with ``keep`` a mask function of
    the points, only those points' classes changed to 1: unclassified)."""
    las = laspy.read(src)
    cls = np.asarray(las.classification).copy()
    if keep is None:
        cls[:] = 0
    else:
        cls[keep(las)] = 1
    las.classification = cls
    las.write(dst)
    return dst


@pytest.fixture(scope="module")
def delft_both(tmp_path_factory):
    for p in DELFT_LAZ + [DELFT_FP]:
        if not p.exists():
            pytest.skip(f"needs external: shared data {p} is absent")
    d = tmp_path_factory.mktemp("delft_nocls")
    bare = [strip_classes(p, d / p.name) for p in DELFT_LAZ]
    classified = tile_buildings(DELFT_LAZ, DELFT_FP, TilingOptions(points_crs=RD))
    unclassified = tile_buildings(bare, DELFT_FP, TilingOptions(points_crs=RD))
    return classified, unclassified


@needs_shared("delft")
def test_delft_without_classes_csf_ground_and_building_points(delft_both):
    (ct, cs), (ut, us) = delft_both
    assert us.ground_model == "csf" and "csf terrain model, vegetation removed" in us.selection
    assert cs.ground_model is None  # the classified cloud keeps the ground-class ring median
    c, u = {t.id: t for t in ct}, {t.id: t for t in ut}
    assert set(u) == set(c)  # every footprint still gets points
    dz = np.array([u[i].ground_z - c[i].ground_z for i in c])
    assert all(u[i].ground.method == "dtm_csf" for i in u)
    assert np.median(np.abs(dz)) < 0.15 and np.percentile(np.abs(dz), 90) < 0.5
    # the height rule against the CSF terrain finds the building's class-6 points
    ratio = np.array([u[i].n_points / c[i].n_points for i in c])
    assert 0.85 < np.median(ratio) < 1.25
    # roofs: the 90th height percentile agrees with the classified selection's
    p90 = np.array([np.percentile(u[i].xyz_world()[:, 2], 90) - np.percentile(c[i].xyz_world()[:, 2], 90)
                    for i in c])
    assert np.median(np.abs(p90)) < 0.3


@needs_shared("delft")
def test_delft_vegetation_is_removed_from_unclassified_points(tmp_path):
    """AHN3 class 1 above the ground in the streets is mostly trees: with a 3 m buffer, the
    unclassified run keeps far fewer of those points than the plain height rule does."""
    bare = [strip_classes(p, tmp_path / p.name) for p in DELFT_LAZ]
    opts = TilingOptions(points_crs=RD, buffer_m=3.0, ground_model="csf")
    with_veg, _ = tile_buildings(bare, DELFT_FP, opts.replace(vegetation=False))
    without, _ = tile_buildings(bare, DELFT_FP, opts)
    xyz, cls = [], []
    for p in DELFT_LAZ:
        las = laspy.read(p)
        xyz.append(np.column_stack([las.x, las.y, las.z]))
        cls.append(np.asarray(las.classification))
    xyz, cls = np.concatenate(xyz), np.concatenate(cls)
    key = lambda a: set(map(tuple, np.round(a, 2)))
    trees, roofs = key(xyz[cls == 1]), key(xyz[cls == 6])

    def count(tiles, which):
        return sum(len(key(t.xyz_world()) & which) for t in tiles)

    kept_all, kept_clean = count(with_veg, trees), count(without, trees)
    assert kept_all > 5000 and kept_clean < 0.5 * kept_all
    assert count(without, roofs) > 0.95 * count(with_veg, roofs)  # the roofs stay


def test_demo_city_without_classes(tmp_path):
    """The demo city (trees, cars, sloping streets) with its classes removed: the CSF run finds the
    buildings the classified run finds, near the same ground, and drops the trees' points."""
    from arcpro_geo.synth.city import make_demo_city

    city = make_demo_city(tmp_path / "demo", n_buildings=12, seed=5)
    bare = [strip_classes(p, tmp_path / p.name) for p in city.laz_paths]
    opts = TilingOptions(layer=city.footprints_layer, min_points=20)
    ct, cs = tile_buildings(city.laz_paths, city.footprints_path, opts)
    ut, us = tile_buildings(bare, city.footprints_path, opts)
    assert us.ground_model == "csf"
    c, u = {t.id: t for t in ct}, {t.id: t for t in ut}
    assert len(set(c) & set(u)) >= len(c) - 1
    both = sorted(set(c) & set(u))
    dz = np.array([u[i].ground_z - c[i].ground_z for i in both])
    assert np.median(np.abs(dz)) < 0.3
    veg = []
    for p in city.laz_paths:
        las = laspy.read(p)
        veg.append(np.column_stack([las.x, las.y, las.z])[np.asarray(las.classification) == 5])
    trees = set(map(tuple, np.round(np.concatenate(veg), 2)))
    picked = sum(len(set(map(tuple, np.round(u[i].xyz_world(), 2))) & trees) for i in both)
    building = sum(u[i].n_points for i in both)
    assert picked < 0.03 * building


@needs_shared("delft")
def test_footprint_with_unclassified_building_points_falls_back_to_height(tmp_path):
    """A real building whose points were left unclassified (class 1): selected by height above the
    ground, with a note that says so, instead of ending as no_points."""
    import shapely

    (ct, _) = tile_buildings(DELFT_LAZ[1:], DELFT_FP, TilingOptions(points_crs=RD, min_points=20))
    target = max((t for t in ct if t.stats.n_files == 1), key=lambda t: t.n_points)
    poly = target.footprint.polygon

    def inside_and_building(las):
        x, y = np.asarray(las.x), np.asarray(las.y)
        return shapely.contains_xy(poly, x, y) & (np.asarray(las.classification) == 6)

    laz = strip_classes(DELFT_LAZ[1], tmp_path / "one_unclassified.laz", keep=inside_and_building)
    tiles, summary = tile_buildings([laz], DELFT_FP, TilingOptions(points_crs=RD, min_points=20))
    got = next(t for t in tiles if t.id == target.id)
    st = next(s for s in summary.footprints if s.id == target.id)
    assert st.status == "ok" and st.note and "unclassified point(s) were selected by height above ground" in st.note
    assert "0 point(s) of classes 6" in st.note and got.stats.note == st.note
    assert got.stats.selection.startswith("fallback: unclassified points")
    assert 0.9 * target.n_points <= got.n_points <= 1.1 * target.n_points
    others = {t.id: t.n_points for t in tiles if t.id != target.id}
    assert others == {t.id: t.n_points for t in ct if t.id != target.id}  # the rest is untouched


def test_empty_class_selection_hints_at_classes_none(tmp_path):
    """No building-class point and no unclassified one either (classes 3/4/5, say): the no_points
    message lists what the footprint holds and names --classes none."""
    from arcpro_geo.tiling.synthetic import make_scene, write_scene_footprints, write_scene_laz

    scene = make_scene(2, seed=1)
    laz = write_scene_laz(scene, tmp_path / "s.laz", 40_000, seed=1)
    fp = write_scene_footprints(scene, tmp_path / "f.gpkg")
    b = scene.buildings[0]

    def first(las):
        x, y = np.asarray(las.x), np.asarray(las.y)
        return (x > b.x0) & (x < b.x1) & (y > b.y0) & (y < b.y1) & (np.asarray(las.classification) == 6)

    las = laspy.read(laz)
    cls = np.asarray(las.classification).copy()
    cls[first(las)] = 5  # high vegetation: nobody's building
    las.classification = cls
    las.write(tmp_path / "veg.laz")
    tiles, summary = tile_buildings([tmp_path / "veg.laz"], fp, TilingOptions(classes=(6,)))
    st = next(s for s in summary.footprints if s.id == b.id)
    assert st.status == "no_points" and "--classes none selects by height above ground" in st.message
    assert "class 5:" in st.message


def test_without_return_numbers_vegetation_is_kept_and_said(tmp_path):
    """A cloud with neither return numbers nor colours has no vegetation cue, so nothing is removed
    as vegetation (roughness took more roof than tree), and the selection says so."""
    from arcpro_geo.synth.city import make_demo_city

    city = make_demo_city(tmp_path / "demo", n_buildings=8, seed=2)
    bare = []
    for p in city.laz_paths:
        las = laspy.read(p)
        n = len(las.points)
        las.classification = np.zeros(n, np.uint8)
        las.return_number, las.number_of_returns = np.ones(n, np.uint8), np.ones(n, np.uint8)
        las.write(tmp_path / p.name)
        bare.append(tmp_path / p.name)
    opts = TilingOptions(layer=city.footprints_layer)
    tiles, summary = tile_buildings(bare, city.footprints_path, opts)
    assert summary.ground_model == "csf" and "vegetation kept: no return numbers" in summary.selection
    off, _ = tile_buildings(bare, city.footprints_path, opts.replace(vegetation=False))
    assert [t.n_points for t in tiles] == [t.n_points for t in off]


def test_unclassified_clutter_on_a_lot_is_not_taken_for_a_building(tmp_path):
    """A footprint over a street (cars and bushes, class 1, under 2.5 m): the fallback does not
    turn them into a building; the footprint ends as no_points and says why."""
    import shapely

    from arcpro_geo.tiling.synthetic import make_scene, write_scene_laz

    scene = make_scene(3, seed=1)
    laz = write_scene_laz(scene, tmp_path / "s.laz", 150_000, seed=1)
    ox, oy = scene.origin_xy
    import geopandas

    lot = shapely.box(ox + 26.0, oy + 0.5, ox + 34.0, oy + 29.5)
    fp = tmp_path / "lot.gpkg"
    geopandas.GeoDataFrame({"id": ["lot"]}, geometry=[lot], crs=scene.crs).to_file(fp)
    las = laspy.read(laz)
    x, y, cls = np.asarray(las.x), np.asarray(las.y), np.asarray(las.classification)
    assert np.count_nonzero(shapely.contains_xy(lot, x, y) & (cls == 1)) > 0  # clutter lies on the lot
    _, summary = tile_buildings([laz], fp, TilingOptions(min_points=20))
    st = summary.footprints[0]
    assert st.status == "no_points" and st.note is None
    assert "unclassified point(s) above ground cover 0 % of the footprint more than 2.5 m up: not taken as the " \
           "building" in st.message


def _coloured_unclassified(city, tmp_path, rng):
    """The demo city's scans as photogrammetry gives them: no classes, no return numbers, but
    colour (16-bit LAS RGB): leaves green, roofs grey, terracotta or dark, the ground grey-brown,
    each point with noise. Returns the new files and, per file, which points were trees."""
    import geopandas as gpd

    fps = gpd.read_file(city.footprints_path, layer=city.footprints_layer).geometry[:6]
    out, trees = [], []
    palette = {"roof": [(0.45, 0.45, 0.47), (0.62, 0.30, 0.22), (0.20, 0.20, 0.22)],
               "ground": [(0.42, 0.38, 0.33)], "tree": [(0.25, 0.45, 0.18), (0.30, 0.50, 0.22)]}
    for i, p in enumerate(city.laz_paths):
        src = laspy.read(p)
        xyz = np.column_stack([src.x, src.y, src.z])
        cls = np.asarray(src.classification)
        if i == 0:  # crowns of trees standing beside six buildings, hanging over their roofs
            crowns = []
            for poly in fps:
                inside = shapely.contains_xy(poly, xyz[:, 0], xyz[:, 1])
                top = float(xyz[inside, 2].max()) if inside.any() else float(xyz[:, 2].min()) + 8
                cx, cy = poly.exterior.coords[0]
                d = rng.normal(size=(400, 3))
                d /= np.linalg.norm(d, axis=1, keepdims=True)
                crowns.append(np.column_stack([cx + 3.5 * d[:, 0], cy + 3.5 * d[:, 1], top + 2.5 + 2.0 * d[:, 2]]))
            xyz = np.concatenate([xyz, *crowns])
            cls = np.concatenate([cls, np.full(len(xyz) - len(cls), 5, np.uint8)])
        las = laspy.LasData(laspy.LasHeader(point_format=7, version="1.4"))
        las.header.scales, las.header.offsets = src.header.scales, src.header.offsets
        if src.header.parse_crs() is not None:
            las.header.add_crs(src.header.parse_crs())
        las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        n = len(cls)
        kind = np.where(cls == 5, "tree", np.where(cls == 6, "roof", "ground"))
        rgb = np.zeros((n, 3))
        for k, colours in palette.items():
            sel = kind == k
            base = np.asarray(colours)[rng.integers(0, len(colours), sel.sum())]
            rgb[sel] = base * rng.uniform(0.8, 1.2, (sel.sum(), 1)) + rng.normal(0, 0.03, (sel.sum(), 3))
        rgb = (np.clip(rgb, 0, 1) * 65535).astype(np.uint16)
        las.red, las.green, las.blue = rgb[:, 0], rgb[:, 1], rgb[:, 2]
        las.classification = np.zeros(n, np.uint8)
        las.return_number, las.number_of_returns = np.ones(n, np.uint8), np.ones(n, np.uint8)
        las.write(tmp_path / p.name)
        out.append(tmp_path / p.name)
        trees.append(cls == 5)
    return out, trees


def test_without_return_numbers_colour_finds_the_trees(tmp_path):
    """Photogrammetry has colours: with neither classes nor return numbers, green cells above the
    terrain are vegetation, so the trees over the footprints go and the buildings' points stay."""
    from arcpro_geo.synth.city import make_demo_city

    city = make_demo_city(tmp_path / "demo", n_buildings=12, seed=3)
    files, trees = _coloured_unclassified(city, tmp_path, np.random.default_rng(0))
    opts = TilingOptions(layer=city.footprints_layer)
    tiles, summary = tile_buildings(files, city.footprints_path, opts)
    assert summary.ground_model == "csf" and "vegetation removed by colour" in summary.selection
    kept, _ = tile_buildings(files, city.footprints_path, opts.replace(vegetation=False))

    def selected(tiles_):
        pts = np.concatenate([t.xyz_world() for t in tiles_])
        return {tuple(np.round(q, 3)) for q in pts}

    tree_pts = set()
    building_pts = set()
    for f, is_tree in zip(files, trees):
        las = laspy.read(f)
        xyz = np.column_stack([las.x, las.y, las.z])
        tree_pts |= {tuple(np.round(q, 3)) for q in xyz[is_tree]}
        building_pts |= {tuple(np.round(q, 3)) for q in xyz[~is_tree]}
    with_colour, without = selected(tiles), selected(kept)
    trees_without = len(without & tree_pts)
    assert trees_without > 50, "the fixture must put trees over footprints"
    assert len(with_colour & tree_pts) <= 0.25 * trees_without  # most tree points over footprints go
    assert len(with_colour & building_pts) >= 0.95 * len(without & building_pts)  # the buildings stay
