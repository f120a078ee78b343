"""Footprint conditioning: the registered outline of a building as extra memory tokens.

In the GIS setting every building comes with its footprint. A model built with
``footprint_tokens = True`` reads it as one memory token per vertex (in the same unit frame as the
points), beside the point encoder's cells, so the decoder can copy the root contour from it and
spend its capacity on heights, roofs and child layers. Each vertex token carries its position,
the vectors to its neighbours, the edge length and the turn at the vertex, plus an embedding of
its index in the ring (the decoder writes contours in ring order). A batch may mix buildings with
and without a footprint: those without get no footprint tokens (the points-only mode of the same
model).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

N_FEATURES = 8


def footprint_features(ring_unit: np.ndarray) -> np.ndarray:
    """(V, 2) CCW ring in the unit frame -> (V, 8) float32 per-vertex features."""
    p = np.asarray(ring_unit, dtype=np.float64)
    nxt, prv = np.roll(p, -1, axis=0) - p, p - np.roll(p, 1, axis=0)
    length = np.linalg.norm(nxt, axis=1)
    turn = prv[:, 0] * nxt[:, 1] - prv[:, 1] * nxt[:, 0]
    turn = turn / np.maximum(np.linalg.norm(prv, axis=1) * length, 1e-12)
    return np.column_stack([p, nxt, -prv, length, turn]).astype(np.float32)


def collate_footprints(rings: list[np.ndarray | None]) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Per building a unit-frame ring or None -> (feats (B, V, 8), mask (B, V)), or None if no
    building of the batch has a footprint."""
    if all(r is None for r in rings):
        return None
    v = max(len(r) for r in rings if r is not None)
    feats = np.zeros((len(rings), v, N_FEATURES), dtype=np.float32)
    mask = np.zeros((len(rings), v), dtype=bool)
    for i, r in enumerate(rings):
        if r is not None:
            feats[i, :len(r)] = footprint_features(r)
            mask[i, :len(r)] = True
    return torch.from_numpy(feats), torch.from_numpy(mask)


class FootprintEncoder(nn.Module):
    """(B, V, 8) vertex features -> (B, V, d) memory tokens."""

    def __init__(self, d_model: int, max_vertices: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(N_FEATURES, d_model), nn.GELU(), nn.Linear(d_model, d_model))
        self.index = nn.Embedding(max_vertices + 1, d_model)
        self.kind = nn.Parameter(torch.zeros(d_model))  # tells footprint tokens from point cells
        self.norm = nn.LayerNorm(d_model)

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        idx = torch.arange(feats.shape[1], device=feats.device).clamp_max(self.index.num_embeddings - 1)
        return self.norm(self.mlp(feats) + self.index(idx)[None] + self.kind)
