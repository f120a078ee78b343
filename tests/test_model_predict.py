"""Predictor and `arcpro predict`: world-frame valid programs, best-of-K, per-file errors."""
import json

import numpy as np
import pytest

from arcpro_geo.dsl import check_program, load_program
from arcpro_geo.model.checkpoint import CheckpointError
from arcpro_geo.model.decode import Strategy
from arcpro_geo.model.predictor import Predictor
from arcpro_geo.processing.cli import main
from model_synth import make_sample, save_tiny_checkpoint


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return save_tiny_checkpoint(tmp_path_factory.mktemp("m") / "tiny.safetensors")


def clouds(n):
    return [make_sample(100 + i).points for i in range(n)]


def test_predictions_are_valid_world_programs_near_the_points(ckpt):
    pred = Predictor.load(ckpt)
    pts = clouds(3)
    out = pred.predict_detailed(pts, strategy=Strategy("beam", beam_size=3, candidates=3))
    for p, c in zip(out, pts):
        check_program(p.program)
        xy = np.array([v for l in p.program.layers for v in l.contour])
        lo, hi = c[:, :2].min(0), c[:, :2].max(0)
        span = (hi - lo).max()
        assert (xy >= lo - span).all() and (xy <= hi + span).all()    # de-normalised into the cloud's frame
        assert p.candidates == 3 and np.isfinite(p.fit)


def test_batching_and_order_do_not_change_results(ckpt):
    pred = Predictor.load(ckpt)
    pts = clouds(4)
    together = pred.predict(pts, batch_size=4)
    alone = [pred.predict([c], batch_size=1)[0] for c in pts]
    assert together == alone


def test_ground_prior_sets_the_ground(ckpt):
    pred = Predictor.load(ckpt)
    pts = clouds(2)
    out = pred.predict(pts, ground_z=[1.25, None])
    assert out[0].ground_z == pytest.approx(1.25)
    check_program(out[0])


def test_bad_inputs_and_missing_default(ckpt, tmp_path, monkeypatch):
    pred = Predictor.load(ckpt)
    with pytest.raises(ValueError, match="#1: 3 points"):
        pred.predict([clouds(1)[0], np.zeros((3, 3))])
    import arcpro_geo.model.predictor as mod
    monkeypatch.setattr(mod, "DEFAULT_WEIGHTS", tmp_path / "nope.safetensors")
    with pytest.raises(CheckpointError, match="default model is missing"):
        Predictor.load()


def test_cli_predict_writes_programs_and_survives_bad_files(ckpt, tmp_path, capsys):
    good = tmp_path / "a.npy"
    np.save(good, clouds(1)[0])
    xyz = tmp_path / "b.xyz"
    np.savetxt(xyz, clouds(2)[1])
    few = tmp_path / "few.npy"
    np.save(few, np.zeros((4, 3)))
    junk = tmp_path / "junk.ply"
    junk.write_text("not a ply")
    out = tmp_path / "out"
    rc = main(["predict", str(good), str(xyz), str(few), str(junk), "--model", str(ckpt), "--out", str(out)])
    assert rc == 1
    err = capsys.readouterr().err
    assert "few.npy" in err and "fewer than the minimum" in err
    for stem in ("a", "b"):
        check_program(load_program(out / f"{stem}.json"))
    single = tmp_path / "one.txt"
    assert main(["predict", str(good), "--model", str(ckpt), "-o", str(single), "--decoding", "beam", "--candidates", "2"]) == 0
    assert main(["predict", str(good), "--model", str(ckpt), "-o", str(single), "--candidates", "2"]) == 2  # greedy: one candidate
    check_program(load_program(single))
    assert main(["predict", str(good), str(xyz), "--model", str(ckpt), "-o", str(single)]) == 2


def test_refinement_is_kept_only_when_it_fits_better(ckpt):
    pred = Predictor.load(ckpt)
    pts = clouds(2)
    plain = pred.predict_detailed(pts, strategy=Strategy("beam", beam_size=2, candidates=2))
    refined = pred.predict_detailed(pts, strategy=Strategy("beam", beam_size=2, candidates=2), refine=True)
    for a, b in zip(plain, refined):
        check_program(b.program)
        assert b.fit <= a.fit + 1e-12
        assert b.refined or b.program == a.program


def test_height_refit_is_kept_only_when_it_fits_better_and_moves_only_heights(ckpt):
    """The shipped model's default path in ``arcpro predict``: the refitted program keeps the decoded
    structure (layers, parents, contours) and is taken only where it fits the points better."""
    pred = Predictor.load(ckpt)
    pts = clouds(3)
    plain = pred.predict_detailed(pts, strategy=Strategy("beam", beam_size=2, candidates=2))
    refit = pred.predict_detailed(pts, strategy=Strategy("beam", beam_size=2, candidates=2), heights=True)
    assert any(b.heights_refit for b in refit)  # a random model's heights are far from any roof
    for a, b in zip(plain, refit):
        check_program(b.program)
        assert b.fit <= a.fit + 1e-12
        if not b.heights_refit:
            assert b.program == a.program
        else:
            assert b.fit < a.fit
            assert [(l.name, l.parent, l.contour) for l in b.program.layers] == \
                [(l.name, l.parent, l.contour) for l in a.program.layers]


def test_cli_predict_refits_heights_unless_told_not_to(ckpt, tmp_path):
    cloud = tmp_path / "b.npy"
    np.save(cloud, clouds(1)[0])
    on, off = tmp_path / "on.json", tmp_path / "off.json"
    assert main(["predict", str(cloud), "--model", str(ckpt), "-o", str(on), "--no-roof-fit"]) == 0
    assert main(["predict", str(cloud), "--model", str(ckpt), "-o", str(off), "--no-height-refit", "--no-roof-fit"]) == 0
    pred = Predictor.load(ckpt)
    (plain,) = pred.predict_detailed([np.load(cloud)])
    (refit,) = pred.predict_detailed([np.load(cloud)], heights=True)
    assert load_program(off) == plain.program and load_program(on) == refit.program
    assert refit.heights_refit and load_program(on) != load_program(off)
