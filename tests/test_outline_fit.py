"""The fitted-roof candidate of a single cloud (arcpro_geo.refine.outline_fit), in the Predictor,
the bench and ``arcpro predict``."""
import numpy as np
import pytest
import shapely

from arcpro_geo.compiler import compile_program
from arcpro_geo.dsl import Layer, Program, Roof, check_program, load_program
from arcpro_geo.model.predictor import Predictor
from arcpro_geo.processing.cli import main
from arcpro_geo.refine.outline_fit import choose_program, cloud_outline, fitted_roofs
from model_synth import save_tiny_checkpoint

L_SHAPE = ((100.0, 200.0), (124.0, 200.0), (124.0, 210.0), (112.0, 210.0), (112.0, 222.0), (100.0, 222.0))


def gabled(ground=3.0, h=7.0, rise=4.0):
    return Program(ground, (Layer("L1", None, h, L_SHAPE[:3] + ((100.0, 210.0),), Roof("gable", rise, 0)),
                            Layer("L2", None, h, ((100.0, 210.0), (112.0, 210.0), (112.0, 222.0), (100.0, 222.0)))))


def cloud(program, n=1500, noise=0.03, seed=0):
    """Points on the compiled surface's walls and roofs (not its floor), with noise."""
    import trimesh

    mesh = compile_program(program).to_trimesh()
    pts, face = trimesh.sample.sample_surface(mesh, 2 * n, seed=seed)
    pts = pts[mesh.face_normals[face][:, 2] > -0.5][:n]
    return pts + np.random.default_rng(seed).normal(0, noise, pts.shape)


def iou(ring, poly):
    a = shapely.Polygon(ring)
    return a.intersection(poly).area / a.union(poly).area


def test_cloud_outline_follows_the_building_and_leaves_the_ground_out():
    truth = shapely.Polygon(L_SHAPE)
    pts = cloud(gabled())
    ring = cloud_outline(pts)
    assert shapely.Polygon(ring).is_valid and shapely.Polygon(ring).exterior.is_ccw
    assert iou(ring, truth) > 0.93  # concave: the L's inner corner is not filled as a convex hull fills it
    assert iou(ring, truth) > iou(tuple(shapely.MultiPoint(pts[:, :2]).convex_hull.exterior.coords)[:-1], truth)
    # a cloud cut out with a box keeps the ground around the building: a known ground leaves it out
    rng = np.random.default_rng(1)
    ground = np.column_stack([rng.uniform(95, 130, 800), rng.uniform(195, 228, 800), 3.0 + rng.normal(0, 0.03, 800)])
    with_ground = np.vstack([pts, ground])
    assert iou(cloud_outline(with_ground, ground_z=3.0), truth) > 0.93
    assert iou(cloud_outline(with_ground), truth) < 0.8
    assert cloud_outline(pts[:5]) is None  # too few points for an outline
    with pytest.raises(ValueError, match="expected"):
        cloud_outline(np.zeros(5))


def test_fitted_roofs_on_the_cloud_outline_recover_the_roof():
    truth = gabled()
    pts = cloud(truth)
    program, rmse, parts = fitted_roofs(pts, cloud_outline(pts, 3.0), 3.0)
    check_program(program)
    assert program.ground_z == 3.0 and parts == len(program.layers) >= 2
    assert rmse < 0.3
    # the ridge at 3 + 7 + 4 m (the search may fit the gable as two sheds meeting there)
    top = max(l.h + (l.roof.rise if l.roof is not None else 0.0) for l in program.layers)
    assert abs(program.ground_z + top - 14.0) < 0.5
    assert fitted_roofs(pts, None, 3.0) is None


def test_choose_program_keeps_the_better_fitting_of_the_two():
    truth = gabled()
    pts = cloud(truth, noise=0.0)
    # a wrong model program (a flat box 3 m too low): the fitted roofs replace it
    wrong = Program(3.0, (Layer("L1", None, 4.0, L_SHAPE),))
    got = choose_program(wrong, pts, ground_z=3.0)
    assert got.source == "roof_fit" and got.outline == "cloud" and got.program != wrong
    assert got.fit_rmse_m < got.model_rmse_m
    assert got.to_dict()["roof_fit_parts"] == len(got.program.layers)
    # the true program fits noise-free points exactly: nothing fitted on an outline inside it beats it
    kept = choose_program(truth, pts, ground_z=3.0)
    assert kept.source == "model" and kept.program == truth and kept.model_rmse_m < 1e-3
    assert kept.fit_rmse_m > kept.model_rmse_m
    # with the footprint given, the roofs are fitted on it; without a ground, on the model's SetGround
    on_fp = choose_program(wrong, pts, ring=L_SHAPE)
    assert on_fp.outline == "footprint" and on_fp.source == "roof_fit" and on_fp.program.ground_z == 3.0
    footprint = shapely.Polygon(L_SHAPE).buffer(1e-6)
    assert all(footprint.covers(shapely.Polygon(l.contour)) for l in on_fp.program.layers)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return save_tiny_checkpoint(tmp_path_factory.mktemp("m") / "tiny.safetensors")


def test_predictor_roof_fit_replaces_a_worse_program_and_says_so(ckpt):
    pred = Predictor.load(ckpt)
    pts = [cloud(gabled(), seed=s) for s in (0, 1)]
    plain = pred.predict_detailed(pts, heights=True)
    fitted = pred.predict_detailed(pts, heights=True, roof_fit=True)
    for a, b in zip(plain, fitted):
        assert a.source == "model" and a.roof_choice is None
        check_program(b.program)
        c = b.roof_choice
        assert c["outline"] == "cloud" and c["source"] == b.source
        if b.source == "roof_fit":
            assert c["roof_fit_rmse_m"] < c["model_rmse_m"] and b.program != a.program and b.repairs == ()
        else:
            assert b.program == a.program
    # an untrained model's programs are far from a gabled L: the fitted roofs win
    assert all(b.source == "roof_fit" for b in fitted)


def test_bench_method_and_cli(ckpt, tmp_path, capsys):
    from arcpro_geo.bench.methods import predict_options
    from arcpro_geo.model.decode import Strategy

    assert predict_options("arcpro-roof-fit") == {"strategy": Strategy(), "heights": True, "roof_fit": True}
    assert "roof_fit" not in predict_options("arcpro-heights")
    path = tmp_path / "b.npy"
    np.save(path, cloud(gabled()))
    assert main(["predict", str(path), "--model", str(ckpt)]) == 0
    out = capsys.readouterr().out
    assert any(line.startswith("# kept ") and "fitted roof part(s) on the cloud's outline" in line
               for line in out.splitlines())
    on, off = tmp_path / "on.json", tmp_path / "off.json"
    assert main(["predict", str(path), "--model", str(ckpt), "-o", str(on)]) == 0
    assert "fitted roof part(s) on the cloud's outline" in capsys.readouterr().err
    assert main(["predict", str(path), "--model", str(ckpt), "-o", str(off), "--no-roof-fit"]) == 0
    assert "fitted roof" not in capsys.readouterr().err
    pred = Predictor.load(ckpt)
    (plain,), (fitted,) = (pred.predict_detailed([np.load(path)], heights=True, roof_fit=r) for r in (False, True))
    assert load_program(off) == plain.program and load_program(on) == fitted.program != plain.program
    assert main(["predict", str(path), "--model", str(ckpt), "--roof-fit-parts", "0"]) == 2
    assert "--roof-fit-parts must be in 1.." in capsys.readouterr().err


def test_cli_predict_fits_the_roofs_on_a_given_footprint(ckpt, tmp_path, capsys):
    path, wkt = tmp_path / "b.npy", tmp_path / "fp.wkt"
    np.save(path, cloud(gabled()))
    wkt.write_text(shapely.Polygon(L_SHAPE).wkt)
    out = tmp_path / "p.json"
    assert main(["predict", str(path), "--model", str(ckpt), "--footprint", str(wkt), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "fitted roof part(s) on the footprint" in err and "is used by the roof fit only" in err
    program = load_program(out)
    check_program(program)
    footprint = shapely.Polygon(L_SHAPE).buffer(1e-6)
    assert all(footprint.covers(shapely.Polygon(l.contour)) for l in program.layers)
    assert shapely.union_all([shapely.Polygon(l.contour) for l in program.layers if l.parent is None]).area \
        == pytest.approx(shapely.Polygon(L_SHAPE).area, rel=1e-6)  # the roots tile the footprint
