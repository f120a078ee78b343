"""Footprint-conditioned models: footprint tokens in the memory, mixed batches, training and
prediction with and without footprints, old checkpoints unaffected."""
import dataclasses

import numpy as np
import pytest
import torch

from arcpro_geo.model.config import RunConfig, TrainConfig, model_config
from arcpro_geo.model.data import SynthBatches, collate, make_example
from arcpro_geo.model.checkpoint import build_metadata, load_model, save_checkpoint
from arcpro_geo.model.footprint import collate_footprints, footprint_features
from arcpro_geo.model.net import ArcProModel
from arcpro_geo.model.predictor import Predictor
from arcpro_geo.model.train import train
from arcpro_geo.synth.airborne import make_airborne_sample
from arcpro_geo.synth.cadastre import cadastral_footprint
from model_synth import make_sample

TINY_FP = model_config("tiny", footprint_tokens=True)


def test_vertex_features_and_padding():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    f = footprint_features(sq)
    assert f.shape == (4, 8) and np.allclose(f[:, 6], 1.0) and np.allclose(f[:, 7], 1.0)  # unit edges, left turns
    feats, mask = collate_footprints([sq, None, sq[:3]])
    assert feats.shape == (3, 4, 8) and mask.tolist() == [[True] * 4, [False] * 4, [True] * 3 + [False]]
    assert collate_footprints([None, None]) is None


def test_footprint_tokens_extend_the_memory_only_where_a_footprint_is_given():
    torch.manual_seed(0)
    model = ArcProModel(TINY_FP).eval()
    s = make_sample(3)
    ring = cadastral_footprint(s.program, np.random.default_rng(0))
    with_fp = make_example(s.program, s.points, TINY_FP, footprint=ring)
    without = make_example(s.program, s.points, TINY_FP)
    assert with_fp.footprint is not None and without.footprint is None
    b = collate([with_fp, without])
    mem, mask = model.encode(b)
    _, cell_mask = model.encoder(b["coords"], b["feats"], 2)
    cells = cell_mask.sum(1)
    assert mem.shape[1] == cell_mask.shape[1] + len(with_fp.footprint)
    assert mask.sum(1).tolist() == [int(cells[0]) + len(with_fp.footprint), int(cells[1])]
    # a model without footprint tokens never keeps a footprint
    assert make_example(s.program, s.points, model_config("tiny"), footprint=ring).footprint is None


def test_the_footprint_changes_the_prediction_and_a_ring_is_validated(tmp_path):
    torch.manual_seed(1)
    model = ArcProModel(TINY_FP)
    path = tmp_path / "fp.safetensors"
    save_checkpoint(path, model, build_metadata(model, step=0))
    loaded, meta = load_model(path)
    assert loaded.cfg.footprint_tokens and meta["model_config"]["footprint_tokens"] is True
    pred = Predictor(loaded, meta)
    assert pred.uses_footprints
    s = make_sample(4)
    ring = np.asarray(cadastral_footprint(s.program, np.random.default_rng(2)))
    a = pred.predict_detailed([s.points], footprints=[ring])[0]
    b = pred.predict_detailed([s.points], footprints=[None])[0]
    c = pred.predict_detailed([s.points], footprints=[ring[::-1]])[0]  # a clockwise ring is read as CCW
    assert a.program == c.program
    mem_a = loaded.encode(collate([make_example(s.program, s.points, TINY_FP, footprint=ring)]))[0]
    mem_b = loaded.encode(collate([make_example(s.program, s.points, TINY_FP)]))[0]
    assert mem_a.shape[1] > mem_b.shape[1]
    assert isinstance(b.program, type(a.program))
    with pytest.raises(ValueError, match="footprint #0"):
        pred.predict_detailed([s.points], footprints=[np.array([[0.0, 0.0], [1.0, np.nan], [0.0, 1.0]])])
    with pytest.raises(ValueError, match="footprints for"):
        pred.predict_detailed([s.points], footprints=[])


def test_a_footprint_model_trains_on_airborne_samples_with_footprint_dropout(tmp_path):
    t = TrainConfig(steps=3, batch_size=4, warmup_steps=1, log_every_steps=1, val_every_steps=3, val_size=4,
                    val_hd_size=1, num_workers=0, generator="arcpro_geo.synth.airborne:make_airborne_sample",
                    synth={"program": {"mode_weights": [["single", 1.0]]}, "scan": {"density_ppm2": [2.0, 8.0]}},
                    checkpoint_minutes=60, footprint_dropout=0.5)
    run = RunConfig(TINY_FP, t, "tiny")
    ds = SynthBatches(t.generator, t.synth, TINY_FP, 4, 0, footprint_dropout=0.5)
    shown = [ds.example(k).footprint is not None for k in range(20)]
    assert 3 <= sum(shown) <= 17  # about half the samples come with their footprint
    rec = train(run, tmp_path / "run", progress=False)
    assert rec["step"] == 3 and np.isfinite(rec["val_loss"])
    _, meta = load_model(tmp_path / "run" / "last.safetensors")
    assert meta["train_config"]["train"]["footprint_dropout"] == 0.5


def test_airborne_samples_carry_a_footprint_that_outlines_the_roots():
    from shapely.geometry import Polygon
    import shapely

    for seed in range(5):
        s = make_airborne_sample(seed)
        roots = shapely.union_all([Polygon(l.contour) for l in s.program.roots()])
        fp = Polygon(s.footprint)
        assert fp.is_valid and fp.intersection(roots).area / fp.union(roots).area > 0.8
        assert len(s.points) >= 10


def test_a_points_only_flat_model_grows_into_a_footprint_reading_roofed_one(tmp_path):
    """Warm start across both: every old weight copied, the footprint encoder fresh; before any
    step the grown model gives the old logits on old tokens when no footprint is shown."""
    from arcpro_geo.dsl import FLAT_GRAMMAR, GRAMMAR
    from arcpro_geo.model.grow import config_growth, transfer_weights

    torch.manual_seed(3)
    flat_cfg = model_config("tiny")
    old = ArcProModel(flat_cfg, FLAT_GRAMMAR).eval()
    new = ArcProModel(TINY_FP, GRAMMAR).eval()
    assert config_growth(flat_cfg, TINY_FP) == ("footprint_tokens",)
    assert config_growth(flat_cfg, dataclasses.replace(TINY_FP, d_model=128)) is None
    fresh = {k: v.clone() for k, v in new.state_dict().items() if k.startswith("footprint.")}
    transfer_weights(old, new)
    assert all(torch.equal(new.state_dict()[k], v) for k, v in fresh.items())
    s = make_sample(5)
    e_old = make_example(s.program, s.points, flat_cfg, FLAT_GRAMMAR)
    b = collate([e_old], FLAT_GRAMMAR)
    lo, _ = old(b)
    ln, _ = new(b)
    ids = torch.tensor([GRAMMAR.id(n) for n in FLAT_GRAMMAR.names])
    assert torch.allclose(ln[..., ids], lo, atol=1e-5)
    # and through arcpro train --init-from, recorded in the lineage
    src = tmp_path / "flat.safetensors"
    save_checkpoint(src, old, build_metadata(old, step=7, samples_seen=70, seed=0))
    t = TrainConfig(steps=1, batch_size=2, warmup_steps=1, log_every_steps=1, val_every_steps=1, val_size=2,
                    val_hd_size=0, num_workers=0, generator="model_synth:make_sample", checkpoint_minutes=60, seed=9)
    train(RunConfig(TINY_FP, t, "tiny"), tmp_path / "grown", progress=False, init_from=src)
    _, meta = load_model(tmp_path / "grown" / "last.safetensors")
    assert meta["lineage"][-1]["added"] == ["footprint_tokens"] and meta["samples_seen"] == 70 + 2


def test_arcpro_predict_footprint(tmp_path, capsys):
    from arcpro_geo.processing.cli import main

    torch.manual_seed(4)
    fp_model = ArcProModel(TINY_FP)
    ck = tmp_path / "fp.safetensors"
    save_checkpoint(ck, fp_model, build_metadata(fp_model, step=0))
    plain = ArcProModel(model_config("tiny"))
    ck_plain = tmp_path / "plain.safetensors"
    save_checkpoint(ck_plain, plain, build_metadata(plain, step=0))
    s = make_sample(6)
    pts = tmp_path / "b.npy"
    np.save(pts, s.points.astype(np.float64))
    ring = cadastral_footprint(s.program, np.random.default_rng(0))
    wkt = tmp_path / "fp.wkt"
    wkt.write_text("POLYGON ((" + ", ".join(f"{x} {y}" for x, y in list(ring) + [ring[0]]) + "))")
    out = tmp_path / "b.json"
    assert main(["predict", str(pts), "--model", str(ck), "--footprint", str(wkt), "-o", str(out)]) == 0
    assert out.is_file()
    capsys.readouterr()
    assert main(["predict", str(pts), "--model", str(ck_plain), "--footprint", str(wkt), "-o", str(out)]) == 0
    assert "does not read footprints" in capsys.readouterr().err
    assert main(["predict", str(pts), str(pts), "--model", str(ck), "--footprint", str(wkt)]) == 2
    bad = tmp_path / "bad.wkt"
    bad.write_text("LINESTRING (0 0, 1 1)")
    assert main(["predict", str(pts), "--model", str(ck), "--footprint", str(bad)]) == 2
    assert "exactly one polygon" in capsys.readouterr().err


def test_ground_in_frame_puts_a_roof_only_clouds_ground_inside_the_unit_cube():
    from arcpro_geo.dsl import Normalization

    rng = np.random.default_rng(0)
    roof = np.column_stack([rng.uniform(0, 10, 300), rng.uniform(0, 8, 300), rng.uniform(6.0, 9.0, 300)])
    plain = Normalization.from_points(roof)
    grounded = Normalization.from_points(roof, ground_z=0.0)
    assert (0.0 - plain.center[2]) / plain.scale < -0.5  # the ground falls out of the z bins
    assert -0.5 <= (0.0 - grounded.center[2]) / grounded.scale <= 0.5
    assert grounded.scale == pytest.approx(10.0, rel=0.02)  # xy still sets the scale
    cfg = dataclasses.replace(TINY_FP, ground_in_frame=True)
    s = make_airborne_sample(2)
    e = make_example(s.program, s.points, cfg)
    assert -0.5 <= e.program_unit.ground_z <= 0.5
