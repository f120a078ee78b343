"""Procedural synthesis: determinism, validity, grammar fit, modes, the validator, sampling."""
from __future__ import annotations

import math
from collections import Counter
from functools import lru_cache

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from arcpro_geo.dsl import GRAMMAR, Normalization, canonicalize, check_program, decode, encode
from arcpro_geo.synth import MODE_NAMES, Sample, SynthConfig, make_sample, preset, sample_points, synth_program
from arcpro_geo.synth.contours import cell_children, contract_child, signed_area, valid_contour
from arcpro_geo.synth.footprints import procedural_footprint

CFG = SynthConfig()
SEEDS = range(120)


@lru_cache(maxsize=None)
def _sample(seed: int, name: str = "paper") -> Sample:
    return make_sample(seed, preset(name))


def _xy(layer) -> np.ndarray:
    return np.asarray(layer.contour, dtype=np.float64)


def test_same_seed_same_sample_and_seeds_differ():
    a, b = make_sample(11), make_sample(11)
    assert a.program == b.program and a.mode == b.mode and a.seed == 11
    assert np.array_equal(a.points, b.points)
    c = make_sample(12)
    assert c.program != a.program


def test_every_sample_is_valid_canonical_and_fits_the_grammar():
    for seed in SEEDS:
        s = _sample(seed)
        check_program(s.program)
        assert s.program == canonicalize(s.program), f"seed {seed}: not in canonical BFS order"
        assert len(s.program.layers) <= GRAMMAR.max_layers
        assert all(3 <= len(l.contour) <= GRAMMAR.max_vertices for l in s.program.layers)
        norm = Normalization.from_points(s.points)
        unit = canonicalize(norm.program_to_unit(s.program))
        tokens = encode(unit)
        assert len(tokens) <= GRAMMAR.max_sequence_length
        assert len(decode(tokens).layers) == len(unit.layers)


def test_points_shape_dtype_and_count_range():
    for seed in SEEDS:
        p = _sample(seed).points
        assert p.dtype == np.float32 and p.ndim == 2 and p.shape[1] == 3
        assert CFG.n_points[0] <= len(p) <= CFG.n_points[1]
        assert np.isfinite(p).all()
    small = SynthConfig(n_points=(300, 300))
    assert len(make_sample(3, small).points) == 300


def test_all_six_modes_occur_with_their_ratios():
    rng = np.random.default_rng(2024)
    counts = Counter(synth_program(rng, CFG)[1] for _ in range(500))
    assert set(counts) == set(MODE_NAMES)
    for mode, weight in CFG.mode_weights:
        assert abs(counts[mode] / 500 - weight) < 0.07, (mode, counts)


def test_mode_structures():
    rng = np.random.default_rng(5)
    seen = {}
    for _ in range(300):
        p, mode = synth_program(rng, CFG)
        seen.setdefault(mode, []).append(p)
    assert all(len(p.layers) == 1 for p in seen["single"])
    for p in seen["stacked"]:
        children = p.children_map()
        assert len(p.layers) >= 2 and len(p.roots()) == 1
        assert all(len(children[l.name]) <= 1 for l in p.layers), "a stacked tower is a chain"
    for p in seen["podium_towers"]:
        assert len(p.children_map()[p.roots()[0].name]) >= 2
    assert all(len(p.roots()) >= 2 for p in seen["multi_root"])
    assert all(p.depth >= 2 and len(p.layers) >= 3 for p in seen["multi_branch"])


def test_children_pass_the_paper_validator():
    for seed in SEEDS:
        p = _sample(seed).program
        by_name = {l.name: l for l in p.layers}
        for layer in p.layers:
            xy = _xy(layer)
            if layer.parent is None:
                assert valid_contour(xy, CFG, margin=0.0), f"seed {seed}: root {layer.name}"
                continue
            if by_name[layer.parent].pitched:
                continue  # a dormer: a roof feature, sized by the roof (tests/test_synth_roofs.py)
            parent_area = signed_area(_xy(by_name[layer.parent]))
            assert valid_contour(xy, CFG, parent_area=parent_area, margin=0.0), f"seed {seed}: {layer.name}"
            lengths = np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1)
            assert lengths.max() < CFG.max_edge_ratio * lengths.min()
            assert 0.15 * parent_area <= signed_area(xy) <= 0.85 * parent_area


def test_siblings_do_not_overlap():
    """Siblings are disjoint cells; contours are rounded to 0.1 mm, so a shared edge may leave a
    sliver far below the check tolerance (1 mm wide), never more."""
    for seed in SEEDS:
        p = _sample(seed).program
        children = p.children_map()
        by_name = {l.name: l for l in p.layers}
        for parent, kids in children.items():
            if parent is None:
                continue
            polys = [Polygon(by_name[k].contour) for k in kids]
            for i in range(len(polys)):
                for j in range(i + 1, len(polys)):
                    limit = 1e-3 * min(polys[i].length, polys[j].length)
                    assert polys[i].intersection(polys[j]).area < limit, f"seed {seed}: {kids[i]} and {kids[j]}"


def test_validator_rejects_what_the_paper_rules_out():
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    assert valid_contour(square, CFG)
    assert not valid_contour(square[::-1], CFG)  # clockwise
    assert not valid_contour(np.array([[0, 0], [10, 0], [0, 10], [10, 10]], float), CFG)  # bow tie
    assert not valid_contour(np.array([[0, 0], [10, 0], [10, 0.5], [0, 0.5]], float), CFG)  # 20:1 edges
    spike = np.array([[0, 0], [10, 0], [10, 3], [0, 0.5]], float)  # 14° corner
    assert not valid_contour(spike, CFG)
    flat = np.array([[0, 0], [5, 0.5], [10, 0], [10, 10], [0, 10]], float)  # 169° corner
    assert not valid_contour(flat, CFG)
    ell = np.array([[0, 0], [10, 0], [10, 5], [5, 5], [5, 10], [0, 10]], float)  # reflex 270° = 90°
    assert valid_contour(ell, CFG)
    assert valid_contour(0.5 * square + 2, CFG, parent_area=100.0)  # 25 %
    assert not valid_contour(0.3 * square + 2, CFG, parent_area=100.0)  # 9 %
    assert not valid_contour(0.95 * square, CFG, parent_area=100.0)  # 90 %
    pinch = np.array([[0, 0], [10, 0], [5, 5], [10, 10], [0, 10], [5, 5.0001]], float)
    assert not valid_contour(pinch, CFG)


def test_contracted_child_keeps_parent_directions_and_stays_inside():
    rng = np.random.default_rng(9)
    made = 0
    for _ in range(60):
        parent, _ = procedural_footprint(rng, CFG)
        child = contract_child(parent, rng, CFG, min_inset=0.2)
        if child is None:
            continue
        made += 1
        assert Polygon(parent).buffer(1e-6).covers(Polygon(child))
        pd = np.roll(parent, -1, axis=0) - parent
        cd = np.roll(child, -1, axis=0) - child
        pa = np.degrees(np.arctan2(pd[:, 1], pd[:, 0])) % 180
        ca = np.degrees(np.arctan2(cd[:, 1], cd[:, 0])) % 180
        for a in ca:  # every child edge is parallel to some parent edge
            assert np.min(np.minimum(abs(pa - a), 180 - abs(pa - a))) < 1e-6
    assert made >= 20


def test_cell_children_are_disjoint_unions_inside_the_parent():
    rng = np.random.default_rng(4)
    made = 0
    for _ in range(60):
        parent, _ = procedural_footprint(rng, CFG)
        kids = cell_children(parent, 3, rng, CFG)
        if kids is None:
            continue
        made += 1
        polys = [Polygon(k) for k in kids]
        assert all(Polygon(parent).buffer(1e-6).covers(p) for p in polys)
        assert shapely.union_all(polys).area == pytest.approx(sum(p.area for p in polys), rel=1e-6)
    assert made >= 15


def _surface_distance(program, pts: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest wall or roof of any layer prism (to the compiled
    mesh's surface when a layer has a pitched roof)."""
    if any(l.pitched for l in program.layers):
        import trimesh

        from arcpro_geo.compiler import compile_program

        m = compile_program(program)
        return trimesh.proximity.closest_point(m.to_trimesh(), pts)[1]
    base = program.base_z()
    best = np.full(len(pts), np.inf)
    for layer in program.layers:
        poly = Polygon(layer.contour)
        z0, z1 = base[layer.name], base[layer.name] + layer.h
        ring_d = shapely.distance(poly.exterior, shapely.points(pts[:, :2]))
        inside = shapely.contains_xy(poly, pts[:, 0], pts[:, 1])
        below = np.clip(z0 - pts[:, 2], 0, None)
        above = np.clip(pts[:, 2] - z1, 0, None)
        dz = below + above
        wall = np.hypot(ring_d, dz)
        roof = np.where(inside, np.abs(pts[:, 2] - z1), np.hypot(ring_d, np.abs(pts[:, 2] - z1)))
        best = np.minimum(best, np.minimum(wall, roof))
    return best


def _extent(program) -> float:
    xy = np.concatenate([_xy(l) for l in program.layers])
    return float(max((xy.max(0) - xy.min(0)).max(), program.max_height))


def test_noiseless_points_lie_on_the_visible_surface():
    cfg = SynthConfig(noise_scale=0.0, n_points=(300, 600))
    for seed in range(40):
        s = make_sample(seed, cfg)
        pts = s.points.astype(np.float64)
        ext = _extent(s.program)
        assert _surface_distance(s.program, pts).max() < 1e-5 * ext + 1e-4
        base = s.program.base_z()
        for layer in s.program.layers:  # nothing strictly inside any prism (hidden faces culled)
            poly = Polygon(layer.contour).buffer(-1e-3 * ext)
            if poly.is_empty:
                continue
            z0, z1 = base[layer.name], base[layer.name] + layer.h
            inside = shapely.contains_xy(poly, pts[:, 0], pts[:, 1]) & (pts[:, 2] > z0 + 1e-3 * ext) & (pts[:, 2] < z1 - 1e-3 * ext)
            assert not inside.any(), f"seed {seed}: points inside {layer.name}"
        assert (pts[:, 2] >= s.program.ground_z - 1e-4).all()  # no ground faces sampled, nothing below


def test_noisy_points_stay_within_the_noise_bound():
    for seed in range(30):
        s = _sample(seed)
        ext = _extent(s.program)
        d = _surface_distance(s.program, s.points.astype(np.float64))
        # max displacement per axis is noise_scale * extent (of the sampled building's box)
        assert d.max() <= math.sqrt(3) * CFG.noise_scale * ext * 1.05 + 1e-3


def test_sample_points_uses_only_the_given_generator():
    p, _ = synth_program(np.random.default_rng(1), CFG)
    a = sample_points(p, np.random.default_rng(7), CFG)
    b = sample_points(p, np.random.default_rng(7), CFG)
    assert np.array_equal(a, b)


def _on_roof(program, pts: np.ndarray) -> np.ndarray:
    """Points on a flat layer's top or on a pitched layer's roof surface."""
    from arcpro_geo.compiler.roofs import roof_shape

    top = program.top_z()
    on = np.zeros(len(pts), dtype=bool)
    for layer in program.layers:
        z1 = top[layer.name]
        inside = shapely.contains_xy(Polygon(layer.contour).buffer(1e-6), pts[:, 0], pts[:, 1])
        if layer.pitched:
            o = np.asarray(layer.contour[0])
            r = roof_shape(np.asarray(layer.contour) - o, layer.roof).value(pts[:, :2] - o)
            on |= inside & (np.abs(pts[:, 2] - z1 - r) < 1e-4) & (r > 1e-6)
        else:
            on |= inside & (np.abs(pts[:, 2] - z1) < 1e-4)
    return on


def test_airborne_preset_makes_walls_sparse():
    def wall_share(name):
        shares = []
        for seed in range(25):
            cfg = preset(name, noise_scale=0.0)
            s = make_sample(seed, cfg)
            shares.append(1 - _on_roof(s.program, s.points.astype(np.float64)).mean())
        return float(np.mean(shares))

    assert wall_share("airborne") < 0.5 * wall_share("paper")


def test_sfm_preset_adds_ground_and_clutter_outside_the_footprint():
    cfg = preset("sfm", ground_prob=1.0, outlier_prob=1.0, noise_scale=0.0)
    for seed in range(10):
        s = make_sample(seed, cfg)
        fp = shapely.union_all([Polygon(l.contour) for l in s.program.roots()])
        out = ~shapely.contains_xy(fp.buffer(1e-3), s.points[:, 0], s.points[:, 1])
        near_ground = np.abs(s.points[:, 2] - s.program.ground_z) < 0.05 * _extent(s.program)
        assert (out & near_ground).mean() > 0.05
        assert len(s.points) <= cfg.n_points[1]


def test_config_rejects_values_beyond_the_grammar():
    with pytest.raises(ValueError, match="max_vertices"):
        SynthConfig(max_vertices=GRAMMAR.max_vertices + 1)
    with pytest.raises(ValueError, match="max_layers"):
        SynthConfig(max_layers=GRAMMAR.max_layers + 1)
    with pytest.raises(ValueError, match="unknown entry"):
        SynthConfig(mode_weights=(("skyscraper", 1.0),))
    with pytest.raises(ValueError, match="probability"):
        SynthConfig(perlin_prob=1.5)
    with pytest.raises(ValueError, match="unknown synthesis preset"):
        preset("lidar")


def test_small_limits_are_respected():
    cfg = SynthConfig(max_layers=3, max_vertices=6)
    for seed in range(60):
        s = make_sample(seed, cfg)
        assert len(s.program.layers) <= 3
        assert all(len(l.contour) <= 6 for l in s.program.layers)
        check_program(s.program)


def test_config_from_toml_style_lists_is_hashable_and_equal():
    a = SynthConfig(n_points=[100, 200], mode_weights=[["single", 1.0]], footprint_paths=["x.gpkg"])
    b = SynthConfig(n_points=(100, 200), mode_weights=(("single", 1.0),), footprint_paths=("x.gpkg",))
    assert a == b and hash(a) == hash(b)


def test_features_survive_quantisation_in_the_unit_cube():
    """Edges, clearances and child insets are at least min_feature_frac of the extent, so the
    tokenised target (bins of 1 % of the extent) keeps every feature."""
    from arcpro_geo.synth.contours import clearance

    for seed in SEEDS:
        p = _sample(seed).program
        ext = _extent(p)
        by_name = {l.name: l for l in p.layers}
        for layer in p.layers:
            xy = _xy(layer)
            assert np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1).min() >= 0.99 * CFG.min_feature_frac * ext
            assert clearance(xy) >= 0.99 * CFG.min_feature_frac * ext
            if layer.parent is not None:
                ring = shapely.linearrings(_xy(by_name[layer.parent]))
                d = shapely.distance(ring, shapely.points(xy))
                assert not ((d > 1e-3) & (d < 0.99 * CFG.min_feature_frac * ext)).any(), f"seed {seed}"


def _prog(ground_z, *layers):
    from arcpro_geo.dsl import Layer, Program

    return Program(ground_z, tuple(Layer(n, p, h, tuple(map(tuple, c))) for n, p, h, c in layers))


def test_hidden_faces_get_no_points_hand_made_cases():
    cfg = SynthConfig(noise_scale=0.0, incomplete_ratio=(0.0, 0.0), n_points=(2000, 2000))
    sq = lambda x0, y0, x1, y1: [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    # a tower standing on the left half of a podium, flush with three podium facades
    tower = _prog(0.0, ("L1", None, 4.0, sq(0, 0, 20, 10)), ("L2", "L1", 16.0, sq(0, 0, 10, 10)))
    pts = sample_points(tower, np.random.default_rng(0), cfg).astype(np.float64)
    on_podium_roof = np.abs(pts[:, 2] - 4.0) < 1e-6
    assert on_podium_roof.any()
    assert (pts[on_podium_roof, 0] >= 10 - 1e-6).all(), "roof under the tower was sampled"
    assert (pts[:, 2] > 0).all()  # no ground face
    # two roots side by side sharing the wall x = 10; the taller one shows its upper part
    pair = _prog(2.0, ("L1", None, 6.0, sq(0, 0, 10, 8)), ("L2", None, 9.0, sq(10, 0, 18, 8)))
    pts = sample_points(pair, np.random.default_rng(1), cfg).astype(np.float64)
    shared = np.abs(pts[:, 0] - 10.0) < 1e-6
    assert shared.any() and (pts[shared, 2] >= 2.0 + 6.0 - 1e-6).all(), "shared wall below the lower roof was sampled"
    # overlapping roots: nothing inside the other prism
    lap = _prog(0.0, ("L1", None, 5.0, sq(0, 0, 10, 10)), ("L2", None, 8.0, sq(6, 2, 16, 8)))
    pts = sample_points(lap, np.random.default_rng(2), cfg).astype(np.float64)
    inside_l2 = (pts[:, 0] > 6 + 1e-6) & (pts[:, 0] < 16 - 1e-6) & (pts[:, 1] > 2 + 1e-6) & (pts[:, 1] < 8 - 1e-6) & (pts[:, 2] < 8 - 1e-6)
    inside_l1 = (pts[:, 0] > 1e-6) & (pts[:, 0] < 10 - 1e-6) & (pts[:, 1] > 1e-6) & (pts[:, 1] < 10 - 1e-6) & (pts[:, 2] < 5 - 1e-6)
    assert not (inside_l1 | inside_l2).any()


def test_density_follows_area_times_face_weight():
    """With unit face weights a box's walls and roof get points in proportion to their areas."""
    cfg = SynthConfig(noise_scale=0.0, incomplete_ratio=(0.0, 0.0), face_weight=(1.0, 1.0), n_points=(2000, 2000))
    box = _prog(0.0, ("L1", None, 10.0, [(0, 0), (20, 0), (20, 10), (0, 10)]))
    pts = sample_points(box, np.random.default_rng(3), cfg)
    roof_share = float(np.mean(np.abs(pts[:, 2] - 10.0) < 1e-5))
    assert roof_share == pytest.approx(200 / (200 + 600), abs=0.03)


from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), max_layers=st.integers(1, 16), max_vertices=st.integers(4, 16),
       n_lo=st.integers(3, 400), preset_name=st.sampled_from(["paper", "airborne", "sfm"]))
def test_any_seed_and_limits_give_a_valid_sample(seed, max_layers, max_vertices, n_lo, preset_name):
    cfg = preset(preset_name, max_layers=max_layers, max_vertices=max_vertices, n_points=(n_lo, n_lo + 50))
    s = make_sample(seed, cfg)
    check_program(s.program)
    assert len(s.program.layers) <= max_layers
    assert all(len(l.contour) <= max_vertices for l in s.program.layers)
    assert n_lo <= len(s.points) <= n_lo + 50 and np.isfinite(s.points).all()
    assert s.mode in MODE_NAMES
