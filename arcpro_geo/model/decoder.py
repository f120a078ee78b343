"""Transformer decoder (pre-LN): causal self-attention, cross-attention to the encoder memory, MLP.

Incremental decoding keeps a :class:`KVCache`: each layer's self-attention keys/values grow by one
position per step, and the cross-attention keys/values of the memory are computed once. Shapes:
``B`` rows (buildings x beams), ``T`` positions, ``M`` memory cells, ``H`` heads, ``dh = d / H``.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import ModelConfig


class LayerCache:
    """Self-attention K/V of one layer, grown by doubling (no O(T^2) copying)."""

    def __init__(self):
        self.k = self.v = None
        self.len = 0
        self.cross_k = self.cross_v = None

    def append(self, k: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        t = k.shape[2]
        if self.k is None:
            cap = max(32, t)
            self.k = k.new_empty(k.shape[0], k.shape[1], cap, k.shape[3])
            self.v = torch.empty_like(self.k)
        elif self.len + t > self.k.shape[2]:
            cap = max(2 * self.k.shape[2], self.len + t)
            nk = self.k.new_empty(self.k.shape[0], self.k.shape[1], cap, self.k.shape[3])
            nv = torch.empty_like(nk)
            nk[:, :, :self.len] = self.k[:, :, :self.len]
            nv[:, :, :self.len] = self.v[:, :, :self.len]
            self.k, self.v = nk, nv
        self.k[:, :, self.len:self.len + t] = k
        self.v[:, :, self.len:self.len + t] = v
        self.len += t
        return self.k[:, :, :self.len], self.v[:, :, :self.len]

    def select(self, idx: torch.Tensor) -> None:
        if self.k is not None:
            self.k, self.v = self.k[idx], self.v[idx]
        if self.cross_k is not None:
            self.cross_k, self.cross_v = self.cross_k[idx], self.cross_v[idx]


class KVCache:
    def __init__(self, n_layers: int):
        self.layers = [LayerCache() for _ in range(n_layers)]

    @property
    def len(self) -> int:
        return self.layers[0].len

    def select(self, idx: torch.Tensor) -> None:
        """Keep / reorder rows (beam search parents, finished rows dropped)."""
        for layer in self.layers:
            layer.select(idx)


class SelfAttention(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.h = cfg.n_heads
        self.qkv = nn.Linear(cfg.d_model, 3 * cfg.d_model)
        self.out = nn.Linear(cfg.d_model, cfg.d_model)
        self.dropout = cfg.dropout

    def forward(self, x: torch.Tensor, layout: "Layout", cache: LayerCache | None) -> torch.Tensor:
        B, T, d = layout.B, layout.T, x.shape[-1]
        qkv = layout.unpack(self.qkv(x))                                   # (B, T, 3d)
        q, k, v = qkv.view(B, T, 3, self.h, d // self.h).permute(2, 0, 3, 1, 4)  # 3 x (B, H, T, dh)
        p = self.dropout if self.training else 0.0
        if cache is None or cache.len == 0:
            if cache is not None:
                cache.append(k, v)
            y = F.scaled_dot_product_attention(q, k, v, is_causal=T > 1, dropout_p=p)
        else:
            past = cache.len
            k, v = cache.append(k, v)
            mask = None
            if T > 1:  # new query i sees every past position and new positions <= i
                j = torch.arange(past + T, device=x.device)
                mask = j[None, :] <= (past + torch.arange(T, device=x.device))[:, None]
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p)
        return self.out(layout.pack(y.transpose(1, 2)))


class CrossAttention(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.h = cfg.n_heads
        self.q = nn.Linear(cfg.d_model, cfg.d_model)
        self.kv = nn.Linear(cfg.d_model, 2 * cfg.d_model)
        self.out = nn.Linear(cfg.d_model, cfg.d_model)
        self.dropout = cfg.dropout

    def forward(self, x, layout: "Layout", memory, mem_mask, cache: LayerCache | None) -> torch.Tensor:
        B, T, d = layout.B, layout.T, x.shape[-1]
        dh = d // self.h
        q = layout.unpack(self.q(x)).view(B, T, self.h, dh).transpose(1, 2)
        if cache is not None and cache.cross_k is not None:
            k, v = cache.cross_k, cache.cross_v
        else:
            M = memory.shape[1]
            k, v = self.kv(memory).view(B, M, 2, self.h, dh).permute(2, 0, 3, 1, 4)
            if cache is not None:
                cache.cross_k, cache.cross_v = k, v
        p = self.dropout if self.training else 0.0
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mem_mask[:, None, None, :], dropout_p=p)
        return self.out(layout.pack(y.transpose(1, 2)))


class Layout:
    """Where the real tokens of a padded (B, T) batch are: blocks run their projections and MLPs
    on the packed (N, d) real tokens only (padding is half of a random batch's positions) and
    unpack to (B, T, d) just for attention."""

    def __init__(self, B: int, T: int, index: torch.Tensor | None):
        self.B, self.T, self.index = B, T, index            # index: flat positions of real tokens

    def unpack(self, x: torch.Tensor) -> torch.Tensor:
        if self.index is None:
            return x.view(self.B, self.T, -1)
        out = x.new_zeros(self.B * self.T, x.shape[-1])
        out[self.index] = x
        return out.view(self.B, self.T, -1)

    def pack(self, x: torch.Tensor) -> torch.Tensor:
        x = x.reshape(self.B * self.T, -1)
        return x if self.index is None else x[self.index]


class DecoderBlock(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.ln1, self.self_attn = nn.LayerNorm(cfg.d_model), SelfAttention(cfg)
        self.ln2, self.cross_attn = nn.LayerNorm(cfg.d_model), CrossAttention(cfg)
        self.ln3 = nn.LayerNorm(cfg.d_model)
        self.mlp = nn.Sequential(nn.Linear(cfg.d_model, cfg.d_ff), nn.GELU(), nn.Linear(cfg.d_ff, cfg.d_model))
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x, layout: Layout, memory, mem_mask, cache: LayerCache | None = None):
        """x: packed real tokens (N, d)."""
        x = x + self.drop(self.self_attn(self.ln1(x), layout, cache))
        x = x + self.drop(self.cross_attn(self.ln2(x), layout, memory, mem_mask, cache))
        return x + self.drop(self.mlp(self.ln3(x)))


class Decoder(nn.Module):
    """Token + position (+ grammar state) embeddings, blocks, final norm, vocabulary head."""

    def __init__(self, cfg: ModelConfig, vocab_size: int, max_len: int, n_phases: int, max_vertices: int, max_layers: int):
        super().__init__()
        self.cfg = cfg
        self.max_len = max_len
        d = cfg.d_model
        self.tok = nn.Embedding(vocab_size, d)
        self.pos = nn.Embedding(max_len, d)
        if cfg.fsm_embeddings:
            self.phase = nn.Embedding(n_phases, d)
            self.vert = nn.Embedding(max_vertices + 1, d)
            self.layer_idx = nn.Embedding(max_layers + 1, d)
        self.drop = nn.Dropout(cfg.dropout)
        self.blocks = nn.ModuleList(DecoderBlock(cfg) for _ in range(cfg.n_layers))
        self.ln = nn.LayerNorm(d)
        self.head = nn.Linear(d, vocab_size, bias=False)

    def forward(self, tokens, state, memory, mem_mask, cache: KVCache | None = None, pad: int | None = None) -> torch.Tensor:
        """tokens (B, T), state (B, T, 3) = [phase, n_vert, n_layers] after each token -> logits
        (B, T, V). With ``pad``, positions holding that token are skipped (their logits are 0)."""
        B, T = tokens.shape
        pos0 = cache.len if cache is not None else 0
        if pos0 + T > self.max_len:
            raise ValueError(f"sequence of {pos0 + T} tokens exceeds the decoder's {self.max_len} positions")
        pos = torch.arange(pos0, pos0 + T, device=tokens.device)
        x = self.tok(tokens) + self.pos(pos)[None]
        if self.cfg.fsm_embeddings:
            x = x + self.phase(state[..., 0]) + self.vert(state[..., 1]) + self.layer_idx(state[..., 2])
        index = None
        if pad is not None and cache is None:
            real = (tokens != pad).reshape(-1)
            if not bool(real.all()):
                index = torch.nonzero(real)[:, 0]
        layout = Layout(B, T, index)
        x = layout.pack(self.drop(x))
        for i, block in enumerate(self.blocks):
            x = block(x, layout, memory, mem_mask, None if cache is None else cache.layers[i])
        return layout.unpack(self.head(self.ln(x)))
