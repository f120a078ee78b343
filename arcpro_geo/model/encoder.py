"""Point-cloud encoder: voxelise, sparse ResNet down to a small grid, flatten into a memory sequence.

Voxelisation is numpy (it runs in DataLoader workers and in the predictor's batching). Each active
voxel carries ``log1p(count)``, the mean position of its points in the unit frame (scaled to
``[-1, 1]``: the convolutions are translation-equivariant, so absolute position must enter as a
feature for the decoder to read coordinates precisely) and the mean offset of the points within
the voxel (sub-voxel precision).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .config import ModelConfig
from .sparse import SparseMaxPool3d, SparseNorm, SparseResBlock, SparseTensor, SubmanifoldConv3d

N_VOXEL_FEATURES = 7


def voxelize(points_unit: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) unit-frame points -> voxel coords (V, 3) int64 (sorted, unique) and features (V, 7)."""
    p = np.asarray(points_unit, dtype=np.float64)
    g = np.clip((p + 0.5) * resolution, 0.0, resolution - 1e-6)
    idx = np.floor(g).astype(np.int64)
    key = (idx[:, 0] * resolution + idx[:, 1]) * resolution + idx[:, 2]
    ukey, inv = np.unique(key, return_inverse=True)
    count = np.bincount(inv, minlength=len(ukey)).astype(np.float64)
    mean = np.stack([np.bincount(inv, weights=p[:, k], minlength=len(ukey)) for k in range(3)], 1) / count[:, None]
    off = np.stack([np.bincount(inv, weights=g[:, k] - idx[:, k] - 0.5, minlength=len(ukey)) for k in range(3)], 1)
    off /= count[:, None]
    coords = np.stack([ukey // resolution ** 2, (ukey // resolution) % resolution, ukey % resolution], 1)
    feats = np.concatenate([np.log1p(count)[:, None], 2.0 * mean, off], 1).astype(np.float32)
    return coords, feats


def collate_voxels(voxels: list[tuple[np.ndarray, np.ndarray]]) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-building (coords, feats) -> batched coords (N, 4) [b, x, y, z] and feats (N, F)."""
    coords = np.concatenate([np.column_stack([np.full(len(c), b), c]) for b, (c, _) in enumerate(voxels)])
    feats = np.concatenate([f for _, f in voxels])
    return torch.from_numpy(coords.astype(np.int64)), torch.from_numpy(feats)


class Encoder(nn.Module):
    """Sparse voxel ResNet: stem, then per stage residual blocks and a /2 max pool."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.stem = SubmanifoldConv3d(N_VOXEL_FEATURES, cfg.stem_channels, bias=False)
        self.stem_norm = SparseNorm(cfg.stem_channels, cfg.norm)
        blocks = []
        c = cfg.stem_channels
        for width, n in zip(cfg.encoder_channels, cfg.encoder_blocks):
            stage = [SparseResBlock(c if i == 0 else width, width, cfg.norm) for i in range(max(n, 1))]
            blocks.append(nn.ModuleList(stage))
            c = width
        self.stages = nn.ModuleList(blocks)
        self.pool = SparseMaxPool3d()
        g = cfg.final_grid
        self.proj = nn.Linear(c, cfg.d_model)
        self.pos = nn.Embedding(g ** 3, cfg.d_model)
        self.out_norm = nn.LayerNorm(cfg.d_model)

    def forward(self, coords: torch.Tensor, feats: torch.Tensor, batch_size: int) -> tuple[torch.Tensor, torch.Tensor]:
        """coords (N, 4), feats (N, F) -> memory (B, M, d) and mask (B, M) (True = a real cell)."""
        x = SparseTensor.from_unsorted(coords, feats, self.cfg.voxel_resolution, batch_size)
        x = self.stem_norm(self.stem(x))
        x = x.with_feats(torch.relu(x.feats))
        for stage in self.stages:
            for block in stage:
                x = block(x)
            x = self.pool(x)
        g = x.resolution
        b = x.coords[:, 0]
        cell = (x.coords[:, 1] * g + x.coords[:, 2]) * g + x.coords[:, 3]
        tok = self.proj(x.feats) + self.pos(cell)                          # (Nc, d)
        counts = torch.bincount(b, minlength=batch_size)
        if bool((counts == 0).any()):
            raise ValueError("a building in the batch has no voxels (empty point cloud)")
        start = torch.cumsum(counts, 0) - counts
        rank = torch.arange(len(b), device=b.device) - start[b]
        m = int(counts.max())
        memory = tok.new_zeros(batch_size, m, tok.shape[1])
        memory[b, rank] = tok
        mask = torch.zeros(batch_size, m, dtype=torch.bool, device=b.device)
        mask[b, rank] = True
        return self.out_norm(memory), mask
