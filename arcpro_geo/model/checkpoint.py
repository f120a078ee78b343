"""Checkpoints that explain themselves: safetensors weights with JSON metadata.

The safetensors header carries (under the key ``arcpro``) the ModelConfig, ``grammar.describe()``,
the grammar version and vocabulary hash, the training step, samples seen, the resolved training
config, seed and library versions. A checkpoint carries its grammar: loading picks the known
grammar (:data:`arcpro_geo.dsl.grammar.GRAMMAR_PRESETS`) with the same version and vocabulary hash
(the flat ``arcpro-grammar/1`` for the shipped model) and refuses any other: its token ids would
mean different things. Files are written atomically (temporary file, then
``os.replace``) so a run killed mid-write never leaves a truncated checkpoint. Safetensors cannot
execute code, unlike pickles; the optimizer state of a resumable run is a separate
``*.train.pt`` read with ``torch.load(weights_only=True)``.
"""
from __future__ import annotations

import json
import os
import platform
import tempfile
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from arcpro_geo.dsl import Grammar
from arcpro_geo.dsl.grammar import GRAMMAR_PRESETS, find_grammar

from .config import ModelConfig
from .net import ArcProModel

META_KEY = "arcpro"
FORMAT = "arcpro-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used here (missing, unreadable, or for another grammar)."""


def _atomic(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def versions() -> dict:
    from arcpro_geo import __version__ as arcpro_version

    import numpy
    return {"arcpro_geo": arcpro_version, "torch": torch.__version__, "numpy": numpy.__version__,
            "python": platform.python_version()}


def build_metadata(model: ArcProModel, **extra) -> dict:
    g = model.grammar
    meta = {"format": FORMAT, "model_config": model.cfg.to_json(), "grammar": g.describe(),
            "grammar_version": g.version, "vocab_hash": g.vocab_hash, "versions": versions()}
    meta.update(extra)
    return meta


def save_checkpoint(path: str | Path, model: ArcProModel, meta: dict, dtype: torch.dtype | None = None) -> None:
    """Weights (optionally cast, e.g. fp16 for shipping) + metadata, written atomically."""
    sd = {}
    for k, v in model.state_dict().items():
        v = v.detach().cpu()
        if dtype is not None and v.is_floating_point():
            v = v.to(dtype)
        sd[k] = v.contiguous()
    header = {META_KEY: json.dumps(meta, sort_keys=True)}
    _atomic(Path(path), lambda tmp: save_file(sd, tmp, metadata=header))


def read_metadata(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        with safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
    except Exception as e:  # safetensors raises its own error types for corrupt headers
        raise CheckpointError(f"{path}: not a readable safetensors checkpoint: {e}") from e
    if META_KEY not in header:
        raise CheckpointError(f"{path}: safetensors file without arcpro metadata (not an arcpro checkpoint)")
    return json.loads(header[META_KEY])


def check_grammar(meta: dict, grammar: Grammar, path) -> None:
    """Refuse a checkpoint that was not trained for ``grammar``."""
    if meta.get("vocab_hash") != grammar.vocab_hash or meta.get("grammar_version") != grammar.version:
        raise CheckpointError(
            f"{path}: checkpoint was trained for grammar {meta.get('grammar_version')} "
            f"(vocab hash {meta.get('vocab_hash')}, {meta.get('grammar')}), but grammar "
            f"{grammar.version} (vocab hash {grammar.vocab_hash}, {grammar.describe()}) is wanted: its tokens "
            "mean different things; retrain or use a matching checkpoint"
        )


def grammar_of(meta: dict, path) -> Grammar:
    """The known grammar a checkpoint was trained for (same version and vocabulary hash)."""
    g = find_grammar(meta.get("grammar_version"), meta.get("vocab_hash"))
    if g is None:
        known = ", ".join(f"{k} = {v.version} (vocab hash {v.vocab_hash})" for k, v in GRAMMAR_PRESETS.items())
        raise CheckpointError(
            f"{path}: checkpoint was trained for grammar {meta.get('grammar_version')} (vocab hash "
            f"{meta.get('vocab_hash')}), which this installation does not know (known: {known}); its tokens "
            "cannot be read; use a matching arcpro-geo version or retrain"
        )
    return g


def load_model(path: str | Path, device: str | torch.device = "cpu", grammar: Grammar | None = None) -> tuple[ArcProModel, dict]:
    """Model in eval mode (float32) with the checkpoint's own grammar, and its metadata. With
    ``grammar``, a checkpoint for another grammar is refused. Raises :class:`CheckpointError`."""
    meta = read_metadata(path)
    if grammar is None:
        grammar = grammar_of(meta, path)
    else:
        check_grammar(meta, grammar, path)
    model = ArcProModel(ModelConfig.from_json(meta["model_config"]), grammar)
    sd = {}
    with safe_open(str(path), framework="pt") as f:
        for k in f.keys():
            sd[k] = f.get_tensor(k)
    own = model.state_dict()
    missing, unexpected = set(own) - set(sd), set(sd) - set(own)
    if missing or unexpected:
        raise CheckpointError(f"{path}: weights do not fit the config (missing {sorted(missing)[:5]}, "
                              f"unexpected {sorted(unexpected)[:5]})")
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in sd.items()})
    return model.to(device).eval(), meta


def export_fp16(src: str | Path, dst: str | Path) -> dict:
    """Re-save a checkpoint with fp16 weights for shipping (metadata kept, ``exported_fp16`` set)."""
    model, meta = load_model(src)
    meta = dict(meta, exported_fp16=True, exported_from=str(Path(src).name))
    save_checkpoint(dst, model, meta, dtype=torch.float16)
    return meta


def save_train_state(path: str | Path, state: dict) -> None:
    _atomic(Path(path), lambda tmp: torch.save(state, tmp))


def load_train_state(path: str | Path) -> dict:
    return torch.load(str(path), map_location="cpu", weights_only=True)
