"""Simulated airborne scans: first returns on the program's surfaces, occlusion, density, tilt."""
import numpy as np
import pytest
from shapely.geometry import Polygon

from arcpro_geo.compiler import compile_program
from arcpro_geo.dsl import Layer, Program, Roof
from arcpro_geo.metrics.mesh import point_to_surface
from arcpro_geo.dsl.roofgeom import unit_shape
from arcpro_geo.synth import make_sample
from arcpro_geo.synth.airborne import BUILDING, VEGETATION, AirborneConfig, scan_building

RECT = ((0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0))
TOWER = ((8.0, 3.0), (12.0, 3.0), (12.0, 7.0), (8.0, 7.0))
PODIUM = Program(2.0, (Layer("L1", None, 6.0, RECT), Layer("L2", "L1", 15.0, TOWER)))


def clean(**kw):
    base = dict(density_ppm2=(10.0, 10.0), noise_m=(0.0, 0.0), overhang_m=(0.0, 0.0), tree_prob=0.0,
                misclass=(0.0, 0.0), scan_angle_deg=(0.0, 0.0))
    base.update(kw)
    return AirborneConfig(**base)


def test_vertical_scan_hits_roofs_only_and_hides_the_roof_under_the_tower():
    s = scan_building(PODIUM, np.random.default_rng(0), clean())
    z = s.points[:, 2]
    assert set(np.round(z, 6)) == {8.0, 23.0}  # podium roof and tower roof, no walls
    under = Polygon(TOWER).contains
    from shapely.geometry import Point
    low_under_tower = [p for p in s.points if p[2] < 10 and under(Point(p[0], p[1]))]
    assert not low_under_tower
    # density: every ray over the footprint returns once
    assert len(s.points) == pytest.approx(10.0 * 200.0, rel=0.1)


def test_tilted_scan_puts_points_on_walls_and_all_points_lie_on_the_solid():
    s = scan_building(PODIUM, np.random.default_rng(1), clean(scan_angle_deg=(20.0, 20.0)))
    assert s.info["wall_share"] > 0.02
    model = compile_program(PODIUM)
    d = point_to_surface(s.points - s.points.mean(axis=0), _shifted(model, s.points.mean(axis=0)))
    assert d.max() < 1e-6


def _shifted(model, c):
    m = model.to_trimesh()
    m.apply_translation(-c)
    return m


def test_pitched_roof_points_follow_the_roof_surface_under_tilt():
    gable = Program(0.0, (Layer("L1", None, 6.0, RECT, Roof("gable", 4.0, 0)),))
    s = scan_building(gable, np.random.default_rng(2), clean(scan_angle_deg=(15.0, 15.0)))
    roof = s.points[s.points[:, 2] > 6.0 + 1e-6]
    expect = 6.0 + 4.0 * unit_shape(RECT, "gable", 0, roof[:, :2])
    assert len(roof) > 1000 and np.abs(roof[:, 2] - expect).max() < 1e-6


def test_overhang_noise_trees_and_misclassification():
    cfg = AirborneConfig(density_ppm2=(10.0, 10.0), noise_m=(0.05, 0.05), overhang_m=(0.8, 0.8), tree_prob=1.0,
                         misclass=(0.02, 0.02), scan_angle_deg=(10.0, 10.0))
    s = scan_building(PODIUM, np.random.default_rng(3), cfg)
    fp = Polygon(RECT)
    from shapely import contains_xy
    assert contains_xy(fp, s.points[:, 0], s.points[:, 1]).all()  # only inside the footprint
    assert (s.classes == VEGETATION).any() and (s.classes == BUILDING).any()
    assert s.info["tree"] and s.info["overhang_m"] == 0.8
    assert len(s.all_points) > len(s.points)


def test_a_seed_fixes_the_scan_and_synthetic_programs_scan_quickly_enough_to_train():
    a = scan_building(PODIUM, np.random.default_rng(7))
    b = scan_building(PODIUM, np.random.default_rng(7))
    assert np.array_equal(a.points, b.points) and a.info == b.info
    counts = [len(scan_building(make_sample(i).program, np.random.default_rng(i)).points) for i in range(20)]
    assert max(counts) <= AirborneConfig().max_rays and np.median(counts) > 50


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="density"):
        AirborneConfig(density_ppm2=(0.0, 1.0))
    with pytest.raises(ValueError, match="scan_angle"):
        AirborneConfig(scan_angle_deg=(0.0, 60.0))


def test_paper_share_mixes_in_the_papers_augmentation():
    from arcpro_geo.synth.airborne import AirborneSampleConfig, make_airborne_sample

    cfg = AirborneSampleConfig(paper_share=1.0)
    s = make_airborne_sample(3, cfg)
    assert s.footprint is not None and len(s.points) >= 200  # the paper's 200-2000 points, walls included
    with pytest.raises(ValueError, match="paper_share"):
        AirborneSampleConfig(paper_share=1.5)
