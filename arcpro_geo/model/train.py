"""Training loop: online synthetic data, AdamW + warm-up/cosine, checkpoints, exact resume, JSONL log.

Run directory layout::

    config.json          resolved run config (model + train)
    log.jsonl            one JSON object per line: train / val / checkpoint / resume events
    last.safetensors     latest weights + metadata        } written together, atomically,
    last.train.pt        optimizer, step, RNG states      } at least every checkpoint_minutes
    best.safetensors     weights with the lowest validation loss so far

``--resume`` reloads ``last.*`` and continues exactly: the data stream is a function of the step
(see :mod:`arcpro_geo.model.data`), and the optimizer, schedule position and RNG are restored.
"""
from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path

import numpy as np
import torch

from arcpro_geo.dsl import GrammarFSM, check_program, decode, ProgramError

from .checkpoint import build_metadata, load_train_state, save_checkpoint, save_train_state
from .config import RunConfig, TrainConfig
from .data import SynthBatches, batch_to, collate, make_loader
from .decode import Strategy, generate, tokens_to_program
from .net import ArcProModel, smoothed_cross_entropy
from .surface import hausdorff


def lr_at(step: int, t: TrainConfig) -> float:
    """Linear warm-up from lr_start to lr_peak, then cosine decay to lr_min at ``t.steps``."""
    if step < t.warmup_steps:
        return t.lr_start + (t.lr_peak - t.lr_start) * step / max(t.warmup_steps, 1)
    frac = min(1.0, (step - t.warmup_steps) / max(t.steps - t.warmup_steps, 1))
    return t.lr_min + 0.5 * (t.lr_peak - t.lr_min) * (1 + math.cos(math.pi * frac))


def make_optimizer(model: ArcProModel, t: TrainConfig) -> torch.optim.AdamW:
    """Weight decay on matrices, embeddings and conv kernels; none on biases and norms."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        (decay if p.dim() >= 2 else no_decay).append(p)
    groups = [{"params": decay, "weight_decay": t.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=t.lr_start, betas=(t.beta1, t.beta2))


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' requested but CUDA is not available")
    return torch.device(name)


@torch.no_grad()
def evaluate(model: ArcProModel, examples, batch_size: int, n_decode: int, device) -> dict:
    """Teacher-forced loss / token accuracy on all examples; greedy decoding of the first
    ``n_decode``: validity before repair and Hausdorff distance (unit frame) after repair."""
    was_training = model.training
    model.eval()
    g, fsm = model.grammar, GrammarFSM(model.grammar)
    tot = {"loss": 0.0, "floor": 0.0, "n": 0, "acc": 0, "num": 0, "num_acc": 0, "num_near": 0, "roof": 0, "roof_acc": 0}
    for i in range(0, len(examples), batch_size):
        b = batch_to(collate(examples[i:i + batch_size], g, fsm), device)
        with _autocast(device):
            logits, _ = model(b)
        tgt = b["targets"]
        loss, floor = smoothed_cross_entropy(logits, tgt, g)
        valid = tgt != g.pad
        n = int(valid.sum())
        pred = logits.argmax(-1)
        numeric = valid & (tgt >= g.num0) & (tgt < g.num0 + g.n_bins)   # roof and edge tokens follow the bins
        tot["loss"] += float(loss) * n
        tot["floor"] += float(floor) * n
        tot["n"] += n
        tot["acc"] += int(((pred == tgt) & valid).sum())
        tot["num"] += int(numeric.sum())
        tot["num_acc"] += int(((pred == tgt) & numeric).sum())
        tot["num_near"] += int((((pred - tgt).abs() <= 1) & numeric).sum())
        if g.has_roofs:  # roof-type tokens: which roof the model picks for each layer
            roof = valid & (tgt >= g.roof0) & (tgt < g.roof0 + len(g.roof_types))
            tot["roof"] += int(roof.sum())
            tot["roof_acc"] += int(((pred == tgt) & roof).sum())
    out = {"val_loss": tot["loss"] / tot["n"], "val_loss_floor": tot["floor"] / tot["n"],
           "token_acc": tot["acc"] / tot["n"], "numeric_acc": tot["num_acc"] / max(tot["num"], 1),
           "numeric_within_1": tot["num_near"] / max(tot["num"], 1)}
    if g.has_roofs:
        out["roof_token_acc"] = tot["roof_acc"] / max(tot["roof"], 1)
    if n_decode > 0:
        ex = examples[:n_decode]
        valid_n, hds, layers_ok = 0, [], 0
        for i in range(0, len(ex), batch_size):
            part = ex[i:i + batch_size]
            b = batch_to(collate(part, g, fsm), device)
            with _autocast(device):
                memory, mask = model.encode(b)
            for e, cands in zip(part, generate(model, memory, mask, Strategy())):
                toks = cands[0]
                try:
                    check_program(decode(toks, g))
                    valid_n += 1
                except ProgramError:
                    pass
                p = tokens_to_program(toks, g)
                layers_ok += len(p.layers) == len(e.program_unit.layers)
                hds.append(hausdorff(p, e.program_unit, n=1000))
        finite = [h for h in hds if np.isfinite(h)]  # inf: the decoded program does not compile
        out.update(validity=valid_n / len(ex), hd_mean=float(np.mean(finite)) if finite else float("inf"),
                   hd_median=float(np.median(hds)), hd_not_compiled=len(hds) - len(finite),
                   layer_count_acc=layers_ok / len(ex))
    model.train(was_training)
    return out


def _autocast(device):
    return torch.autocast(device_type="cuda", dtype=torch.bfloat16, enabled=device.type == "cuda")


class _Stop:
    """SIGTERM / SIGINT -> finish the current step, checkpoint, exit cleanly."""

    def __init__(self):
        self.flag = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, *_):
        self.flag = True

    def __exit__(self, *exc):
        for sig, h in self._old.items():
            signal.signal(sig, h)


def train(run: RunConfig, out_dir: str | Path, resume: bool = False, threads: int | None = None,
          time_limit_minutes: float | None = None, progress: bool = True,
          init_from: str | Path | None = None) -> dict:
    """Train (or continue) a run in ``out_dir``; returns the last log record.

    ``init_from`` warm-starts a new run from the weights of another checkpoint (same model config;
    fresh optimizer and schedule). A checkpoint of the flat grammar may seed a run of the roofed
    one (:func:`arcpro_geo.model.grow.transfer_weights`; the lineage records the change of
    grammar). Its samples count carries over, so ``samples_seen``
    in this run's checkpoints is the total the weights have seen; its lineage is recorded in the
    metadata. Use another ``seed`` than the checkpoint's runs, or the data stream repeats theirs.
    """
    t = run.train
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(threads or t.threads)
    device = pick_device(t.device)
    torch.manual_seed(t.seed)
    grammar = run.grammar_spec
    model = ArcProModel(run.model, grammar).to(device)
    opt = make_optimizer(model, t)
    step, samples, best, elapsed0 = 0, 0, math.inf, 0.0
    log_path = out / "log.jsonl"
    lineage: list = []
    if resume and init_from is not None:
        raise ValueError("--resume continues a run, --init-from starts one: give only one")
    if resume:
        step, samples, best, elapsed0 = _restore(out, run, model, opt, device)
        lineage = _read_lineage(out)
    elif (out / "last.safetensors").exists():
        raise FileExistsError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    elif init_from is not None:
        lineage = _warm_start(Path(init_from), run, model, device)
        samples = lineage[-1]["samples_seen_total"]
        (out / "lineage.json").write_text(json.dumps(lineage, indent=2))
    (out / "config.json").write_text(json.dumps(run.to_json(), indent=2))
    ds = SynthBatches(t.generator, t.synth, run.model, t.batch_size, t.seed, grammar,
                      footprint_dropout=t.footprint_dropout)
    val = ds.validation_examples(t.val_size)

    def log(rec: dict) -> dict:
        with log_path.open("a") as f:
            f.write(json.dumps(rec) + "\n")
        return rec

    def checkpoint(kind: str = "last") -> None:
        meta = build_metadata(model, step=step, samples_seen=samples, train_config=run.to_json(),
                              seed=t.seed, elapsed_s=elapsed0 + time.time() - t_start, lineage=lineage)
        save_train_state(out / "last.train.pt", {
            "step": step, "samples_seen": samples, "best_val_loss": best, "optimizer": opt.state_dict(),
            "torch_rng": torch.get_rng_state(), "elapsed_s": elapsed0 + time.time() - t_start,
            "cuda_rng": torch.cuda.get_rng_state() if device.type == "cuda" else torch.zeros(0, dtype=torch.uint8),
        })
        save_checkpoint(out / "last.safetensors", model, meta)
        log({"event": "checkpoint", "step": step, "samples_seen": samples})

    if resume:
        log({"event": "resume", "step": step, "samples_seen": samples})
    elif lineage:
        log({"event": "init", "step": 0, "samples_seen": samples, "init_from": lineage[-1]})
    t_start = last_ckpt = last_log = time.time()
    samples_at_log = samples
    deadline = t_start + 60 * time_limit_minutes if time_limit_minutes else math.inf
    rec: dict = {}
    bar = _progress(progress, step, t.steps)
    model.train()
    with _Stop() as stop:
        for batch in make_loader(ds, step, t.steps, t.num_workers):
            assert batch["step"] == step, "data stream out of step"
            lr = lr_at(step, t)
            for grp in opt.param_groups:
                grp["lr"] = lr
            gen_errors, gen_first = batch.pop("generator_errors", (0, None))
            if gen_errors:
                log({"event": "generator_errors", "step": step, "count": gen_errors, "first": gen_first})
            b = batch_to(batch, device)
            with _autocast(device):
                _, loss = model(b, b["targets"])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            gnorm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), t.grad_clip))
            opt.step()
            loss = float(loss.detach())
            step += 1
            samples += b["batch_size"]
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.3f}", lr=f"{lr:.2e}")
            now = time.time()
            if step % t.log_every_steps == 0:
                rec = log({"event": "train", "step": step, "loss": loss, "lr": lr, "grad_norm": gnorm,
                           "samples_seen": samples, "samples_per_s": (samples - samples_at_log) / max(now - last_log, 1e-9),
                           "elapsed_s": elapsed0 + now - t_start})
                last_log, samples_at_log = now, samples
            if step % t.val_every_steps == 0 or step == t.steps:
                v = evaluate(model, val, t.batch_size, t.val_hd_size, device)
                rec = log({"event": "val", "step": step, "samples_seen": samples, **v})
                if v["val_loss"] < best:
                    best = v["val_loss"]
                    save_checkpoint(out / "best.safetensors", model, build_metadata(
                        model, step=step, samples_seen=samples, train_config=run.to_json(), seed=t.seed, val=v,
                        lineage=lineage))
            if now - last_ckpt >= 60 * t.checkpoint_minutes or stop.flag or now > deadline:
                checkpoint()
                last_ckpt = time.time()
            if stop.flag or now > deadline:
                break
        else:
            checkpoint()
    if bar is not None:
        bar.close()
    return rec


def _restore(out: Path, run: RunConfig, model, opt, device) -> tuple[int, int, float, float]:
    from .checkpoint import CheckpointError, load_model

    if not (out / "last.safetensors").exists() or not (out / "last.train.pt").exists():
        raise CheckpointError(f"--resume: no last.safetensors / last.train.pt in {out}")
    saved, meta = load_model(out / "last.safetensors", device)
    if saved.cfg != run.model:
        raise CheckpointError(f"--resume: the model config differs from the checkpoint's ({meta['model_config']})")
    if saved.grammar != model.grammar:
        raise CheckpointError(f"--resume: the checkpoint is for grammar {saved.grammar.version}, the config asks for "
                              f"{model.grammar.version} ([model] grammar = {run.grammar!r})")
    state = load_train_state(out / "last.train.pt")
    if state["step"] != meta["step"]:
        raise CheckpointError(f"--resume: weights (step {meta['step']}) and optimizer state (step {state['step']}) differ")
    model.load_state_dict(saved.state_dict())
    opt.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["torch_rng"])
    if device.type == "cuda" and state["cuda_rng"].numel():
        torch.cuda.set_rng_state(state["cuda_rng"])
    return int(state["step"]), int(state["samples_seen"]), float(state["best_val_loss"]), float(state["elapsed_s"])


def _warm_start(path: Path, run: RunConfig, model, device) -> list:
    """Load ``path``'s weights into ``model``; returns the lineage (earlier runs, then this start)."""
    from .checkpoint import CheckpointError, load_model

    from .grow import compatibility_problem, config_growth, transfer_weights

    saved, meta = load_model(path, device)
    added = config_growth(saved.cfg, run.model)
    if added is None:
        raise CheckpointError(f"--init-from: {path} has another model config ({meta['model_config']})")
    if meta.get("seed") == run.train.seed or any(r.get("seed") == run.train.seed for r in meta.get("lineage", [])):
        raise CheckpointError(f"--init-from: {path} was trained with seed {run.train.seed}; pass another --seed "
                              "so this run does not replay its samples")
    grown = saved.grammar != model.grammar
    if grown:
        why = compatibility_problem(saved.grammar, model.grammar)
        if why is not None:
            raise CheckpointError(f"--init-from: {path} is a {saved.grammar.version} model, which cannot seed a "
                                  f"{model.grammar.version} run: {why}")
    if grown or added:
        transfer_weights(saved, model)
    else:
        model.load_state_dict(saved.state_dict())
    earlier = list(meta.get("lineage", []))
    entry = {"checkpoint": path.name, "step": meta.get("step"), "seed": meta.get("seed"),
             "samples_seen_total": int(meta.get("samples_seen") or 0), "vocab_hash": meta.get("vocab_hash")}
    if grown:
        entry.update(grammar_version=saved.grammar.version, grown_to=model.grammar.version,
                     grown_to_vocab_hash=model.grammar.vocab_hash)
    if added:
        entry.update(added=list(added))
    earlier.append(entry)
    return earlier


def _read_lineage(out: Path) -> list:
    f = out / "lineage.json"
    return json.loads(f.read_text()) if f.exists() else []


def _progress(enabled: bool, initial: int, total: int):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True)
