"""Loss, overfitting, checkpoints and exact resume on the tiny config."""
import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from arcpro_geo.dsl import GRAMMAR, Grammar
from arcpro_geo.model.checkpoint import CheckpointError, build_metadata, export_fp16, load_model, read_metadata, save_checkpoint
from arcpro_geo.model.config import RunConfig, TrainConfig, load_run_config, model_config
from arcpro_geo.model.data import SynthBatches, collate, make_example
from arcpro_geo.model.decode import generate
from arcpro_geo.model.net import ArcProModel, smoothed_cross_entropy
from arcpro_geo.model.train import lr_at, train
from model_synth import make_sample

TINY = model_config("tiny")


def examples(n, start=0):
    return [make_example(s.program, s.points, TINY) for s in (make_sample(i) for i in range(start, start + n))]


def test_label_smoothing_targets():
    g = GRAMMAR
    V = g.vocab_size
    tgt = torch.tensor([[g.num0 + 5, g.num0, g.eos, g.pad]])
    # logits proportional to log of a distribution q: loss = cross-entropy(p, q)
    q = torch.full((4, V), 1e-9)
    q[0, g.num0 + 4:g.num0 + 7] = torch.tensor([0.25, 0.5, 0.25])
    q[1, g.num0:g.num0 + 2] = torch.tensor([0.75, 0.25])
    q[2] = 0.05 / (V - 1)
    q[2, g.eos] = 0.95
    q = q / q.sum(1, keepdim=True)
    loss, floor = smoothed_cross_entropy(q.log()[None], tgt, g)
    # at the optimum the loss is close to its floor, the mean entropy of the three targets
    h_num = -(0.5 * math.log(0.5) + 2 * 0.25 * math.log(0.25))
    h_edge = -(0.75 * math.log(0.75) + 0.25 * math.log(0.25))
    h_nn = -(0.95 * math.log(0.95) + 0.05 * math.log(0.05 / (V - 1)))
    assert float(floor) == pytest.approx((h_num + h_edge + h_nn) / 3, rel=1e-6)
    assert float(loss) == pytest.approx(float(floor), abs=0.02)
    worse, _ = smoothed_cross_entropy(torch.zeros(1, 4, V), tgt, g)
    assert float(worse) > float(loss) + 1


def test_lr_schedule():
    t = TrainConfig(steps=100, warmup_steps=10, lr_peak=1e-3, lr_start=1e-7, lr_min=1e-7)
    assert lr_at(0, t) == pytest.approx(1e-7)
    assert lr_at(10, t) == pytest.approx(1e-3)
    assert lr_at(55, t) == pytest.approx(0.5 * (1e-3 + 1e-7), rel=1e-6)
    assert lr_at(100, t) == pytest.approx(1e-7)


def test_overfitting_a_handful_reaches_the_floor_and_reproduces_tokens():
    torch.manual_seed(0)
    ex = examples(4)
    batch = collate(ex)
    model = ArcProModel(TINY)
    opt = torch.optim.AdamW(model.parameters(), lr=4e-3, weight_decay=0.0)
    for _ in range(250):
        _, loss = model(batch, batch["targets"])
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        logits, _ = model(batch)
        loss, floor = smoothed_cross_entropy(logits, batch["targets"], GRAMMAR)
        out = generate(model, *model.encode(batch))
    assert float(loss) - float(floor) < 0.05, (float(loss), float(floor))
    for e, cands in zip(ex, out):
        assert cands[0] == e.tokens.tolist()


def test_checkpoint_round_trip_fp16_export_and_grammar_mismatch(tmp_path):
    torch.manual_seed(1)
    model = ArcProModel(TINY).eval()
    batch = collate(examples(3))
    path = tmp_path / "m.safetensors"
    save_checkpoint(path, model, build_metadata(model, step=7, samples_seen=56))
    loaded, meta = load_model(path)
    assert meta["step"] == 7 and meta["vocab_hash"] == GRAMMAR.vocab_hash and loaded.cfg == TINY
    with torch.no_grad():
        assert torch.equal(model(batch)[0], loaded(batch)[0])
    half = tmp_path / "half.safetensors"
    export_fp16(path, half)
    assert half.stat().st_size < 0.6 * path.stat().st_size
    m16, meta16 = load_model(half)
    assert meta16["exported_fp16"] is True
    with torch.no_grad():
        torch.testing.assert_close(m16(batch)[0], model(batch)[0], atol=0.05, rtol=0.05)
    with pytest.raises(CheckpointError, match="grammar"):
        load_model(path, grammar=Grammar(n_bins=50))
    with pytest.raises(CheckpointError, match="not found"):
        load_model(tmp_path / "missing.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        read_metadata(tmp_path / "junk.safetensors")


def run_config(steps):
    t = TrainConfig(steps=steps, batch_size=4, warmup_steps=2, log_every_steps=2, val_every_steps=4, val_size=4,
                    val_hd_size=2, num_workers=0, generator="model_synth:make_sample", checkpoint_minutes=60)
    return RunConfig(TINY, t, "tiny")


def test_resume_continues_exactly(tmp_path):
    train(run_config(6), tmp_path / "a", progress=False)
    rec = train(run_config(3), tmp_path / "b", progress=False)
    assert rec["step"] == 3
    train(run_config(6), tmp_path / "b", resume=True, progress=False)
    a, meta_a = load_model(tmp_path / "a" / "last.safetensors")
    b, meta_b = load_model(tmp_path / "b" / "last.safetensors")
    assert meta_a["step"] == meta_b["step"] == 6 and meta_b["samples_seen"] == 24
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k
    events = [json.loads(line)["event"] for line in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert "resume" in events and events[-1] == "checkpoint"
    with pytest.raises(FileExistsError):
        train(run_config(6), tmp_path / "a", progress=False)


def test_warm_start_carries_weights_samples_and_lineage(tmp_path):
    import dataclasses

    train(run_config(4), tmp_path / "a", progress=False)
    src = tmp_path / "a" / "last.safetensors"
    with pytest.raises(CheckpointError, match="another --seed"):
        train(run_config(2), tmp_path / "same-seed", progress=False, init_from=src)
    cfg = run_config(2)
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed=7))
    with pytest.raises(ValueError, match="only one"):
        train(cfg, tmp_path / "both", resume=True, progress=False, init_from=src)
    train(cfg, tmp_path / "b", progress=False, init_from=src)
    _, meta = load_model(tmp_path / "b" / "last.safetensors")
    assert meta["samples_seen"] == 16 + 8 and meta["seed"] == 7
    assert meta["lineage"] == [{"checkpoint": "last.safetensors", "step": 4, "seed": 0, "samples_seen_total": 16,
                                "vocab_hash": meta["vocab_hash"]}]
    events = [json.loads(line) for line in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert events[0]["event"] == "init" and events[0]["samples_seen"] == 16
    # a resumed warm start keeps its lineage
    train(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=3)), tmp_path / "b", resume=True,
          progress=False)
    _, meta = load_model(tmp_path / "b" / "last.safetensors")
    assert meta["samples_seen"] == 28 and len(meta["lineage"]) == 1
    # seeds of the whole lineage are refused, not only the last one
    cfg9 = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed=7))
    with pytest.raises(CheckpointError, match="seed 7"):
        train(cfg9, tmp_path / "c", progress=False, init_from=tmp_path / "b" / "last.safetensors")


def test_data_stream_is_a_function_of_the_step():
    ds = SynthBatches("model_synth:make_sample", {}, TINY, batch_size=3, run_seed=5)
    assert torch.equal(ds[4]["tokens"], ds[4]["tokens"])
    assert not torch.equal(ds[4]["feats"][:10], ds[5]["feats"][:10])
    val = ds.validation_examples(3)
    assert all(e.seed >= 2 ** 31 for e in val)


def test_config_file(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[model]\npreset = "tiny"\nd_model = 32\n[train]\nsteps = 5\n[train.synth]\nnoise_m = 0.1\n')
    rc = load_run_config(p)
    assert rc.model.d_model == 32 and rc.train.steps == 5 and rc.train.synth == {"noise_m": 0.1}
    p.write_text('[train]\nstepz = 5\n')
    with pytest.raises(ValueError, match="stepz"):
        load_run_config(p)


def test_cli_train_and_export(tmp_path):
    from arcpro_geo.processing.cli import main

    cfg = tmp_path / "t.toml"
    cfg.write_text('[model]\npreset = "tiny"\n[train]\nsteps = 4\nbatch_size = 2\nwarmup_steps = 1\nval_every_steps = 4\n'
                   'val_size = 2\nval_hd_size = 1\nnum_workers = 0\ngenerator = "model_synth:make_sample"\n')
    out = tmp_path / "run"
    assert main(["train", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    assert main(["train", "--config", str(cfg), "--out", str(out), "--quiet"]) == 2      # exists, no --resume
    assert main(["train", "--config", str(cfg), "--out", str(out), "--resume", "--steps", "6", "--quiet"]) == 0
    assert read_metadata(out / "last.safetensors")["step"] == 6
    assert main(["train", "--export-fp16", str(out / "last.safetensors"), str(tmp_path / "half.safetensors")]) == 0
    assert read_metadata(tmp_path / "half.safetensors")["exported_fp16"] is True


def test_cli_resume_keeps_the_runs_own_configuration(tmp_path, capsys):
    """A run started with --seed 7 and resumed with the config file alone (whose seed is another)
    must not go on with the file's seed: that is refused, saying which field differs; a resume
    without --config continues with the run's own configuration (config.json), more steps allowed."""
    import json

    from arcpro_geo.processing.cli import main

    cfg = tmp_path / "t.toml"
    cfg.write_text('[model]\npreset = "tiny"\n[train]\nsteps = 4\nbatch_size = 2\nwarmup_steps = 1\nval_every_steps = 4\n'
                   'val_size = 2\nval_hd_size = 1\nnum_workers = 0\ngenerator = "model_synth:make_sample"\n')
    out = tmp_path / "run"
    assert main(["train", "--config", str(cfg), "--out", str(out), "--seed", "7", "--steps", "2", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["train", "--config", str(cfg), "--out", str(out), "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "train.seed = 7 (the run)" in err and "config.json" in err and "Traceback" not in err
    assert main(["train", "--out", str(out), "--resume", "--seed", "8", "--quiet"]) == 2
    assert "train.seed = 7" in capsys.readouterr().err
    assert json.loads((out / "config.json").read_text())["train"]["seed"] == 7  # nothing rewritten
    assert main(["train", "--out", str(out), "--resume", "--steps", "4", "--quiet"]) == 0
    assert read_metadata(out / "last.safetensors")["step"] == 4
    assert json.loads((out / "config.json").read_text())["train"]["seed"] == 7
    assert main(["train", "--resume", "--quiet"]) == 2  # no run named


def test_sigterm_to_the_process_group_checkpoints_with_a_synthesis_worker(tmp_path):
    """A kill of the whole process group (what Ctrl-C in a terminal or a job scheduler does) must
    checkpoint, not crash on the killed DataLoader worker. Triggered when the first training record
    is logged, never after a sleep."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    cfg = tmp_path / "t.toml"
    cfg.write_text('[model]\npreset = "tiny"\n[train]\nsteps = 100000\nbatch_size = 2\nwarmup_steps = 1\n'
                   'log_every_steps = 1\nval_every_steps = 100000\nval_size = 2\nval_hd_size = 0\nnum_workers = 1\n'
                   'generator = "model_synth:make_sample"\n')
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent))
    proc = subprocess.Popen([sys.executable, "-m", "arcpro_geo.processing.cli", "train", "--config", str(cfg),
                             "--out", str(out), "--no-progress"], env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = out / "log.jsonl"
    try:
        while proc.poll() is None:
            if log.exists() and '"event": "train"' in log.read_text():
                break
            try:
                proc.wait(timeout=0.05)
            except subprocess.TimeoutExpired:
                pass
        assert proc.poll() is None, proc.stderr.read()
        os.killpg(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, err[-2000:]
    events = [json.loads(line)["event"] for line in log.read_text().splitlines()]
    assert events[-1] == "checkpoint"
    assert read_metadata(out / "last.safetensors")["step"] >= 1


def test_checkpoints_carry_their_grammar_and_unknown_ones_are_refused(tmp_path):
    from arcpro_geo.dsl import FLAT_GRAMMAR
    from arcpro_geo.model.predictor import DEFAULT_WEIGHTS, Predictor

    torch.manual_seed(2)
    flat = ArcProModel(TINY, FLAT_GRAMMAR).eval()
    path = tmp_path / "flat.safetensors"
    save_checkpoint(path, flat, build_metadata(flat, step=0))
    meta = read_metadata(path)
    assert meta["grammar_version"] == "arcpro-grammar/1" and meta["vocab_hash"] == "c3809c812bf07380"
    loaded, _ = load_model(path)
    assert loaded.grammar == FLAT_GRAMMAR and loaded.decoder.phase.num_embeddings == 16
    with pytest.raises(CheckpointError, match="arcpro-grammar/1 .* but grammar arcpro-grammar/2"):
        load_model(path, grammar=GRAMMAR)
    odd = tmp_path / "odd.safetensors"
    save_checkpoint(odd, flat, dict(build_metadata(flat), grammar_version="arcpro-grammar/7"))
    with pytest.raises(CheckpointError, match="arcpro-grammar/7 .* does not know"):
        load_model(odd)
    from arcpro_geo.processing.predictor import ModelLoadError, resolve_spec
    with pytest.raises(ModelLoadError, match="does not know"):
        resolve_spec(str(odd))
    # the predictor decodes with the model's own grammar: flat programs from a flat model
    pts = [make_sample(3, dataclasses.replace(_synth_cfg(), roof_prob=1.0)).points]
    out = Predictor.load(path).predict(pts)
    assert all(l.roof is None for l in out[0].layers)
    roofed = ArcProModel(TINY, GRAMMAR).eval()
    save_checkpoint(tmp_path / "roofs.safetensors", roofed, build_metadata(roofed, step=0))
    p2 = Predictor.load(tmp_path / "roofs.safetensors")
    assert p2.grammar == GRAMMAR
    assert len(p2.predict(pts)[0].layers) >= 1
    # the shipped model is a roofed one that reads footprints, grown from a flat one
    shipped, meta = load_model(DEFAULT_WEIGHTS)
    assert shipped.grammar == GRAMMAR and meta["vocab_hash"] == GRAMMAR.vocab_hash
    assert meta["model_config"]["footprint_tokens"] and meta["lineage"][0]["vocab_hash"] == "c3809c812bf07380"


def _synth_cfg():
    from model_synth import SynthConfig

    return SynthConfig()


def test_grown_model_matches_the_flat_one_on_flat_tokens_then_trains_roofs(tmp_path):
    from arcpro_geo.dsl import FLAT_GRAMMAR, GrammarFSM
    from arcpro_geo.model.grow import grow_model
    from arcpro_geo.model.net import teacher_states

    cfg = run_config(2)
    flat_run = dataclasses.replace(cfg, grammar="flat")
    train(flat_run, tmp_path / "flat", progress=False)
    old, _ = load_model(tmp_path / "flat" / "last.safetensors")
    assert old.grammar == FLAT_GRAMMAR
    torch.manual_seed(5)
    new = grow_model(old, GRAMMAR).eval()
    assert new.grammar == GRAMMAR and new.decoder.phase.num_embeddings == 20
    assert new.decoder.pos.num_embeddings == GRAMMAR.max_sequence_length > old.decoder.pos.num_embeddings
    e = make_example(make_sample(1).program, make_sample(1).points, TINY, FLAT_GRAMMAR)
    n_prefix = 5 + 5 + 3 * 3                     # up to the third vertex of the first contour
    toks = e.tokens[None, :n_prefix]
    batch = collate([e], FLAT_GRAMMAR)
    with torch.no_grad():
        mem = old.encode(batch)
        assert torch.equal(mem[0], new.encode(batch)[0])
        a = old.decode_step(torch.from_numpy(toks), torch.from_numpy(teacher_states(toks, GrammarFSM(FLAT_GRAMMAR))), *mem, None)
        b = new.decode_step(torch.from_numpy(toks), torch.from_numpy(teacher_states(toks, GrammarFSM(GRAMMAR))), *mem, None)
    V1 = FLAT_GRAMMAR.vocab_size
    assert b.shape[-1] == GRAMMAR.vocab_size
    torch.testing.assert_close(b[..., :V1], a, rtol=0, atol=1e-5)
    # new rows are freshly initialised, not zeros or copies
    assert new.decoder.head.weight[V1:].std() > 0.01
    # a roofed run warm-starts from the flat checkpoint, trains and records the change of grammar
    roofed = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed=3, steps=2, synth={"roof_prob": 0.7}))
    rec = train(roofed, tmp_path / "roofs", progress=False, init_from=tmp_path / "flat" / "last.safetensors")
    assert math.isfinite(rec["val_loss"]) and 0.0 <= rec["roof_token_acc"] <= 1.0
    m, meta = load_model(tmp_path / "roofs" / "last.safetensors")
    assert m.grammar == GRAMMAR and meta["samples_seen"] == 8 + 8
    step = meta["lineage"][-1]
    assert step["grammar_version"] == "arcpro-grammar/1" and step["grown_to"] == "arcpro-grammar/2"
    assert step["vocab_hash"] == FLAT_GRAMMAR.vocab_hash and step["grown_to_vocab_hash"] == GRAMMAR.vocab_hash
    # a roofed checkpoint cannot seed a flat run (its roof tokens would have nowhere to go)
    with pytest.raises(CheckpointError, match="cannot seed a arcpro-grammar/1 run"):
        train(dataclasses.replace(flat_run, train=dataclasses.replace(cfg.train, seed=9)), tmp_path / "back",
              progress=False, init_from=tmp_path / "roofs" / "last.safetensors")
    # the roofed config cannot resume the flat run
    with pytest.raises(CheckpointError, match="grammar arcpro-grammar/1"):
        train(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=3)), tmp_path / "flat",
              resume=True, progress=False)


def test_roofed_samples_tokenise_with_their_roofs():
    from arcpro_geo.dsl import decode

    s = next(s for s in (make_sample(i, dataclasses.replace(_synth_cfg(), roof_prob=1.0)) for i in range(10)))
    e = make_example(s.program, s.points, TINY)
    assert decode(e.tokens, GRAMMAR).layers[0].roof.type == s.program.layers[0].roof.type
    from arcpro_geo.dsl import FLAT_GRAMMAR
    assert make_example(s.program, s.points, TINY, FLAT_GRAMMAR) is None   # flat grammar: not representable


def test_config_names_its_grammar(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[model]\npreset = "tiny"\n[train]\nsteps = 5\n')
    assert load_run_config(p).grammar == "roofs" and load_run_config(p).grammar_spec == GRAMMAR
    p.write_text('[model]\npreset = "tiny"\ngrammar = "flat"\n[train]\nsteps = 5\n')
    rc = load_run_config(p)
    assert rc.grammar == "flat" and RunConfig.from_json(rc.to_json()) == rc
    p.write_text('[model]\npreset = "tiny"\ngrammar = "curvy"\n')
    with pytest.raises(ValueError, match="unknown grammar 'curvy'"):
        load_run_config(p)


def test_a_generator_error_on_some_seeds_is_logged_not_fatal(tmp_path):
    t = TrainConfig(steps=3, batch_size=4, warmup_steps=1, log_every_steps=1, val_every_steps=3, val_size=2,
                    val_hd_size=0, num_workers=1, generator="model_synth:flaky_sample", checkpoint_minutes=60)
    rec = train(RunConfig(TINY, t, "tiny", grammar="flat"), tmp_path / "run", progress=False)
    assert rec["step"] == 3
    events = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    errs = [e for e in events if e["event"] == "generator_errors"]
    assert errs and all(e["count"] >= 1 and "synthetic failure" in e["first"] for e in errs)
