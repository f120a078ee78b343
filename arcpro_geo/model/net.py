"""The ArcPro network: sparse voxel encoder + transformer decoder, and the paper's smoothed loss.

``forward(batch, targets=None)`` takes a batch from :mod:`arcpro_geo.model.data` (voxels, input
tokens and the grammar state after each input token) and returns ``(logits, loss)``.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from arcpro_geo.dsl import GRAMMAR, Grammar, GrammarFSM
from arcpro_geo.dsl.fsm import FSMState, n_phases

from .config import ModelConfig
from .decoder import Decoder, KVCache
from .encoder import Encoder
from .footprint import FootprintEncoder

NON_NUMERIC_TARGET = 0.95   # paper: non-numeric targets 0.95, the rest spread evenly
NUMERIC_TARGET = 0.5        # paper: numeric targets 0.5 on the bin, 0.25 on each neighbour
NUMERIC_NEIGHBOUR = 0.25


def state_features(s: FSMState, grammar: Grammar) -> np.ndarray:
    """(B, 3) int64 [phase, vertices in contour, layers so far] of FSM states, clipped to the
    embedding tables."""
    return np.stack([s.phase, np.minimum(s.n_vert, grammar.max_vertices),
                     np.minimum(s.n_layers, grammar.max_layers)], 1).astype(np.int64)


def teacher_states(tokens: np.ndarray, fsm: GrammarFSM) -> np.ndarray:
    """(B, T) token ids -> (B, T, 3) grammar state after each token (for teacher forcing)."""
    B, T = tokens.shape
    out = np.empty((B, T, 3), dtype=np.int64)
    s = fsm.initial(B)
    for t in range(T):
        s = fsm.step(s, tokens[:, t])
        out[:, t] = state_features(s, fsm.g)
    return out


def smoothed_cross_entropy(logits: torch.Tensor, targets: torch.Tensor, grammar: Grammar) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean label-smoothed cross-entropy over non-PAD targets, and its floor (the mean entropy of
    the smoothed target distributions: the loss of a perfect model).

    Numeric target bin k: 0.5 on k, 0.25 on k-1 and k+1; at the range ends the missing neighbour's
    0.25 goes back to k. Non-numeric target: 0.95 on it, 0.05 spread over the other V-1 tokens.
    """
    V = logits.shape[-1]
    lp = F.log_softmax(logits.float(), dim=-1)                          # (B, T, V)
    valid = targets != grammar.pad
    t = targets.clamp(0, V - 1)
    numeric = (t >= grammar.num0) & (t < grammar.num0 + grammar.n_bins)
    k = t - grammar.num0
    first, last = numeric & (k == 0), numeric & (k == grammar.n_bins - 1)
    g = lambda idx: lp.gather(-1, idx.clamp(0, V - 1)[..., None])[..., 0]
    lp_t, lp_l, lp_r = g(t), g(t - 1), g(t + 1)
    w_l = torch.where(numeric & ~first, NUMERIC_NEIGHBOUR, 0.0)
    w_r = torch.where(numeric & ~last, NUMERIC_NEIGHBOUR, 0.0)
    w_c = torch.where(numeric, 1.0 - w_l - w_r, NON_NUMERIC_TARGET)
    rest = (1.0 - NON_NUMERIC_TARGET) / (V - 1)
    nn_loss = -(w_c * lp_t + rest * (lp.sum(-1) - lp_t))
    num_loss = -(w_c * lp_t + w_l * lp_l + w_r * lp_r)
    loss = torch.where(numeric, num_loss, nn_loss)
    ent = lambda w: torch.where(w > 0, -w * torch.log(w.clamp_min(1e-12)), torch.zeros_like(w))
    floor_num = ent(w_c) + ent(w_l) + ent(w_r)
    floor_nn = ent(torch.full_like(w_c, NON_NUMERIC_TARGET)) - (1.0 - NON_NUMERIC_TARGET) * np.log(rest)
    floor = torch.where(numeric, floor_num, floor_nn)
    n = valid.sum().clamp_min(1)
    return (loss * valid).sum() / n, (floor * valid).sum() / n


class ArcProModel(nn.Module):
    def __init__(self, cfg: ModelConfig, grammar: Grammar = GRAMMAR):
        super().__init__()
        self.cfg, self.grammar = cfg, grammar
        self.encoder = Encoder(cfg)
        self.decoder = Decoder(cfg, grammar.vocab_size, grammar.max_sequence_length, n_phases(grammar),
                               grammar.max_vertices, grammar.max_layers)
        self.footprint = FootprintEncoder(cfg.d_model, grammar.max_vertices) if cfg.footprint_tokens else None
        self.apply(self._init)

    @staticmethod
    def _init(m: nn.Module) -> None:
        if isinstance(m, nn.Linear):
            nn.init.normal_(m.weight, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.Embedding):
            nn.init.normal_(m.weight, std=0.02)

    def encode(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """-> memory (B, M, d), mask (B, M): the point encoder's cells, then (footprint models, for
        batches with ``fp_feats`` (B, V, 8) / ``fp_mask`` (B, V)) one token per footprint vertex."""
        memory, mask = self.encoder(batch["coords"], batch["feats"], batch["batch_size"])
        if self.footprint is not None and batch.get("fp_feats") is not None:
            memory = torch.cat([memory, self.footprint(batch["fp_feats"]).to(memory.dtype)], 1)
            mask = torch.cat([mask, batch["fp_mask"]], 1)
        return memory, mask

    def decode_step(self, tokens, state, memory, mem_mask, cache: KVCache | None) -> torch.Tensor:
        """Logits (B, T, V) for new tokens (B, T) given the cache (None: the whole prefix)."""
        return self.decoder(tokens, state, memory, mem_mask, cache)

    def forward(self, batch: dict, targets: torch.Tensor | None = None):
        """batch: coords (N, 4), feats (N, F), batch_size, tokens (B, T), state (B, T, 3).
        Returns logits (B, T, V) and the smoothed loss (None without targets)."""
        memory, mem_mask = self.encode(batch)
        logits = self.decoder(batch["tokens"], batch["state"], memory, mem_mask, pad=self.grammar.pad)
        if targets is None:
            return logits, None
        loss, _ = smoothed_cross_entropy(logits, targets, self.grammar)
        return logits, loss

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
