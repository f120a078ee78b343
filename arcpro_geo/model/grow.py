"""Warm-starting a model for a larger grammar from a checkpoint of a smaller one.

A roofed model (``arcpro-grammar/2``) can start from a trained flat one (``arcpro-grammar/1``):
every weight is copied; the token embedding and the output head are copied row by row by token
name (the flat grammar's tokens keep their names, and their ids, in the roofed one), the position
and grammar-state embeddings row by row by index (a phase id, a vertex count, a layer count and a
position mean the same in both). Rows the old model has no counterpart for (roof and edge tokens,
the roof phases, positions beyond the old maximum length) keep the new model's own
initialisation. Before any training step the grown model therefore gives, for every prefix the
old grammar accepts, exactly the old model's logits on the old tokens.
"""
from __future__ import annotations

import torch

from arcpro_geo.dsl import Grammar

from .net import ArcProModel

BY_NAME = ("decoder.tok.weight", "decoder.head.weight")
BY_INDEX = ("decoder.pos.weight", "decoder.phase.weight", "decoder.vert.weight", "decoder.layer_idx.weight")


def compatibility_problem(old: Grammar, new: Grammar) -> str | None:
    """Why weights for ``old`` cannot seed a model for ``new`` (None: they can)."""
    if old.n_bins != new.n_bins:
        return f"numeric bins differ ({old.n_bins} vs {new.n_bins})"
    if old.max_layers > new.max_layers or old.max_vertices > new.max_vertices:
        return "the new grammar allows fewer layers or vertices"
    fields = {f.name: (f.lo, f.hi) for f in new.fields}
    for f in old.fields:
        if fields.get(f.name) != (f.lo, f.hi):
            return f"numeric field {f.name} covers another range in the new grammar"
    missing = [n for n in old.names if n not in set(new.names)]
    if missing:
        return f"tokens {missing[:5]} of the old grammar are not in the new one"
    return None


#: Config fields a warm start may switch on, and the weights that then start from the new model's
#: own initialisation (a footprint-reading model grown from a points-only one).
ADDABLE = {"footprint_tokens": "footprint."}
#: Config fields that change only how inputs are prepared, not the weights: free in a warm start.
FREE = ("ground_in_frame",)


def config_growth(old_cfg, new_cfg) -> tuple[str, ...] | None:
    """The ADDABLE features ``new_cfg`` switches on over ``old_cfg`` (None: the configs differ
    otherwise, so no warm start)."""
    import dataclasses

    added = tuple(k for k in ADDABLE if getattr(new_cfg, k) and not getattr(old_cfg, k))
    same = {k: getattr(new_cfg, k) for k in (*added, *FREE)}
    if dataclasses.replace(old_cfg, **same) != new_cfg:
        return None
    return added


@torch.no_grad()
def transfer_weights(old: ArcProModel, new: ArcProModel) -> None:
    """Copy ``old``'s weights into ``new`` (the same ModelConfig up to :data:`ADDABLE` features, a
    grammar that is the old one or extends it)."""
    added = config_growth(old.cfg, new.cfg)
    if added is None:
        raise ValueError("a warm start needs the same model config (up to switching on footprint_tokens)")
    fresh = tuple(ADDABLE[k] for k in added)
    why = compatibility_problem(old.grammar, new.grammar)
    if why is not None:
        raise ValueError(f"cannot grow a {old.grammar.version} model into {new.grammar.version}: {why}")
    src, dst = old.state_dict(), new.state_dict()
    odd = {k for k in set(src) ^ set(dst) if not (k in dst and k.startswith(fresh))}
    if odd:
        raise ValueError(f"the models' weights differ: {sorted(odd)[:5]}")
    rows = torch.tensor([new.grammar.id(n) for n in old.grammar.names])
    for k, v in dst.items():
        if k not in src:
            continue  # an added feature's weights keep their initialisation
        o = src[k]
        if k in BY_NAME:
            v[rows] = o.to(v.dtype)
        elif k in BY_INDEX and o.shape[1:] == v.shape[1:] and o.shape[0] <= v.shape[0]:
            v[:o.shape[0]] = o.to(v.dtype)
        elif o.shape == v.shape:
            v.copy_(o)
        else:
            raise ValueError(f"weight {k}: shape {tuple(o.shape)} does not fit {tuple(v.shape)}")


def grow_model(old: ArcProModel, grammar: Grammar) -> ArcProModel:
    """A new model for ``grammar`` (initialised as usual, from the torch RNG) with ``old``'s weights."""
    new = ArcProModel(old.cfg, grammar).to(next(old.parameters()).device)
    transfer_weights(old, new)
    return new.train(old.training)
