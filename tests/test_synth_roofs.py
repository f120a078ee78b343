"""Synthetic roofs: ratios by building class, pitch range, ridge orientation, dormers, the flat-only
setting reproducing the samples from before roofs, and sampling of sloped faces."""
from __future__ import annotations

import hashlib
import math
from collections import Counter
from functools import lru_cache

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from arcpro_geo.compiler import compile_program
from arcpro_geo.compiler.roofs import roof_shape
from arcpro_geo.dsl import Layer, Program, Roof, check_program
from arcpro_geo.dsl.roofcheck import is_convex
from arcpro_geo.synth import SynthConfig, make_sample, preset, sample_points, synth_program
from arcpro_geo.synth.roofs import _run, ridge_edge

SEEDS = range(300)


@lru_cache(maxsize=None)
def _programs():
    out = []
    for seed in SEEDS:
        out.append(synth_program(np.random.default_rng(seed))[0])
    return out


def _leaf_classes(program):
    cfg = SynthConfig()
    kids = program.children_map()
    base = program.base_z()
    for l in program.layers:
        if kids.get(l.name):
            yield l, "parent"
            continue
        if l.parent is not None and program.layer(l.parent).pitched:
            yield l, "dormer"
            continue
        eave = base[l.name] + l.h - program.ground_z
        small = abs(l.area) <= cfg.roof_small_area_m2 and eave <= cfg.roof_small_height_m
        yield l, "small" if small else "large"


def test_flat_setting_reproduces_the_samples_from_before_roofs():
    # sha256 of the points of arcpro-synth/1 (the synthesiser before roofs existed), default config
    pinned = {0: "b7e42edefc4ec6d5", 1: "943f721756a4095d", 2: "73058c183015201c", 7: "dd2f742c8ef29953"}
    for seed, digest in pinned.items():
        s = make_sample(seed, preset("flat"))
        assert not any(l.pitched for l in s.program.layers)
        assert hashlib.sha256(np.ascontiguousarray(s.points).tobytes()).hexdigest()[:16] == digest


def test_roof_ratios_follow_the_building_class():
    by_class: dict[str, Counter] = {"small": Counter(), "large": Counter(), "parent": Counter(), "dormer": Counter()}
    for p in _programs():
        for layer, cls in _leaf_classes(p):
            by_class[cls][layer.roof.type if layer.pitched else "flat"] += 1
    small, large = by_class["small"], by_class["large"]
    pitched_small = 1 - small["flat"] / sum(small.values())
    pitched_large = 1 - large["flat"] / sum(large.values())
    assert pitched_small > 0.6 and pitched_large < 0.35, (small, large)
    # gable leads (hip and pyramid fall back to gable on non-convex contours; small annexes use
    # the shed-heavy annex table)
    assert small["gable"] > max(small["hip"], small["shed"], small["flat"])
    assert (small["hip"] + small["pyramid"]) / sum(small.values()) > 0.1
    # parents stay flat unless they carry dormers (children on a pitched roof)
    for p in _programs():
        kids = p.children_map()
        for l in p.layers:
            if kids.get(l.name) and l.pitched:
                assert all(p.layer(k).pitched for k in kids[l.name])  # only dormers stand on a roof


def test_pitch_range_ridge_orientation_and_convexity():
    cfg = SynthConfig()
    long_ridge = total = 0
    for p in _programs():
        for l in p.layers:
            if not l.pitched or l.parent is not None and p.layer(l.parent).pitched:
                continue  # dormers have their own proportions
            c = np.asarray(l.contour)
            if l.roof.type in ("hip", "pyramid"):
                assert is_convex(l.contour)
            pitch = math.degrees(math.atan2(l.roof.rise, _run(c, l.roof.type, l.roof.edge)))
            assert cfg.roof_pitch_deg[0] - 0.05 <= pitch <= cfg.roof_pitch_deg[1] + 0.05, (l, pitch)
            if l.roof.type in ("gable", "shed"):
                total += 1
                d = np.roll(c, -1, axis=0) - c
                u = d / np.hypot(d[:, 0], d[:, 1])[:, None]
                long_ridge += abs(u[l.roof.edge] @ u[ridge_edge(c, True)]) > 0.999  # parallel to the longest edge
    assert 0.55 < long_ridge / total < 0.9


def test_heights_stay_within_the_limit_and_programs_are_valid():
    cfg = SynthConfig()
    for p in _programs()[:120]:
        check_program(p)
        base = p.base_z()
        top = max(base[l.name] + l.h + (l.roof.rise if l.pitched else 0) for l in p.layers)
        assert top - p.ground_z <= cfg.total_height_m[1] + 1e-3


def test_dormers_occur_and_compile():
    with_dormers = [p for p in _programs() if any(l.parent and p.layer(l.parent).pitched for l in p.layers)]
    assert len(with_dormers) >= 4  # about 2 % of buildings: small rectangles under gable or hip
    for p in with_dormers[:8]:
        for d in p.layers:
            if d.parent and p.layer(d.parent).pitched:  # flush with a facade, inside the house
                parent = Polygon(p.layer(d.parent).contour)
                assert parent.buffer(1e-3).covers(Polygon(d.contour))  # coordinates are rounded to 0.1 mm
                assert Polygon(d.contour).exterior.intersection(parent.exterior.buffer(1e-3)).length > 0.9
                assert Polygon(d.contour).area < 0.2 * parent.area
        m = compile_program(p)  # watertight, exact volume (post-conditions)
        assert m.volume > 0


def test_sloped_roofs_get_points_and_hidden_parts_none():
    cfg = preset("paper", noise_scale=0.0, incomplete_ratio=(0.0, 0.0))
    seen = 0
    for seed in range(80):
        s = make_sample(seed, cfg)
        roofs = [l for l in s.program.layers if l.pitched and l.parent is None]
        if not roofs:
            continue
        base = s.program.base_z()
        pts = s.points.astype(np.float64)
        for l in roofs:
            eave = base[l.name] + l.h
            shape = roof_shape(np.asarray(l.contour) - l.contour[0], l.roof)
            poly = Polygon(l.contour).buffer(-1e-3)
            inside = shapely.contains_xy(poly, pts[:, 0], pts[:, 1])
            r = shape.value(pts[:, :2] - l.contour[0])
            above = pts[:, 2] > eave + 1e-6
            on_roof = inside & above & (np.abs(pts[:, 2] - eave - r) < 1e-4)
            under = inside & above & (pts[:, 2] < eave + r - 1e-3)
            kids = [c for c in s.program.layers if c.parent == l.name]
            if not kids:
                assert not under.any()  # nothing inside the roof volume
            seen += on_roof.sum() > 0
    assert seen >= 5


def test_roof_settings_are_validated():
    with pytest.raises(ValueError, match="roof_small_weights"):
        SynthConfig(roof_small_weights=(("mansard", 1.0),))
    with pytest.raises(ValueError, match="roof_pitch_deg"):
        SynthConfig(roof_pitch_deg=(10.0, 85.0))
    with pytest.raises(ValueError, match="dormer_prob"):
        SynthConfig(dormer_prob=1.5)
    flat = SynthConfig(roof_small_weights=(("flat", 1.0),), roof_large_weights=(("flat", 1.0),),
                       roof_annex_weights=(("flat", 1.0),))
    p, _ = synth_program(np.random.default_rng(3), flat)
    assert not any(l.pitched for l in p.layers)


def test_no_point_lies_inside_a_roofed_solid():
    """Noise-free points of roofed programs (dormers included) never lie strictly inside any
    layer's solid: below a roof counts as inside, so a dormer's walls under its parent's roof and
    the parent's roof under the dormer get no points."""
    cfg = preset("paper", noise_scale=0.0, incomplete_ratio=(0.0, 0.0))
    house = Program(0.0, (
        Layer("L1", None, 6.0, ((0.0, 0.0), (14.0, 0.0), (14.0, 9.0), (0.0, 9.0)), Roof("gable", 4.0, 0)),
        Layer("L2", "L1", 2.2, ((3.0, 0.0), (5.5, 0.0), (5.5, 2.5), (3.0, 2.5)), Roof("gable", 1.2, 1)),
        Layer("L3", "L1", 9.0, ((10.5, 5.5), (13.0, 5.5), (13.0, 8.0), (10.5, 8.0)), Roof("pyramid", 3.0)),
    ))
    cases = [(house, sample_points(house, np.random.default_rng(k), cfg)) for k in range(3)]
    checked = 0
    for seed in range(200):
        s = make_sample(seed, cfg)
        if any(l.pitched for l in s.program.layers):
            cases.append((s.program, s.points))
        if len(cases) >= 43:
            break
    for program, points in cases:
        pts = points.astype(np.float64)
        base = program.base_z()
        ext = float(np.ptp(pts, axis=0).max())
        for l in program.layers:
            poly = Polygon(l.contour).buffer(-1e-3 * ext)
            if poly.is_empty:
                continue
            o = np.asarray(l.contour[0])
            r = roof_shape(np.asarray(l.contour) - o, l.roof).value(pts[:, :2] - o) if l.pitched else 0.0
            top = base[l.name] + l.h + r
            inside = shapely.contains_xy(poly, pts[:, 0], pts[:, 1]) & (pts[:, 2] > base[l.name] + 1e-3 * ext) & (pts[:, 2] < top - 1e-3 * ext)
            assert not inside.any(), (program, l.name)
        checked += 1
    assert checked >= 43
