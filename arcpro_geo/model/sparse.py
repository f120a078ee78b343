"""Sparse 3D convolution in plain torch.

A :class:`SparseTensor` is a set of active voxels of a batch of grids: integer coordinates
``(N, 4) = [b, x, y, z]`` sorted by their linearised key, and features ``(N, C)``. Neighbours are
found by ``searchsorted`` on the sorted keys, so no hash table or custom kernel is needed; each
convolution is one gather (a missing neighbour reads a zero row) and one matmul. Gather and matmul
are deterministic on CPU and CUDA, and autograd handles the backward pass.

* :class:`SubmanifoldConv3d` (kernel 3): outputs only at the input's active sites, so the set of
  active voxels does not dilate through a residual stage (Graham et al., "submanifold" convs).
* :class:`SparseMaxPool3d` (kernel 2, stride 2) and :class:`SparseStridedConv3d` (kernel 2,
  stride 2): outputs at every coarse cell with at least one active child.

Each equals its dense ``torch.nn.functional`` counterpart at the output's active sites
(``tests/test_model_sparse.py``).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import torch
from torch import nn

_OFFSETS3 = torch.tensor(list(itertools.product((-1, 0, 1), repeat=3)), dtype=torch.long)  # (27, 3)
_OFFSETS2 = torch.tensor(list(itertools.product((0, 1), repeat=3)), dtype=torch.long)      # (8, 3)


def linear_keys(coords: torch.Tensor, resolution: int) -> torch.Tensor:
    """(N, 4) [b, x, y, z] -> (N,) int64 keys, ordered by batch then x, y, z."""
    r = resolution
    return ((coords[:, 0] * r + coords[:, 1]) * r + coords[:, 2]) * r + coords[:, 3]


def lookup(keys: torch.Tensor, query: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Index of each query key in sorted ``keys``, or ``len(keys)`` where absent or not valid."""
    n = keys.numel()
    pos = torch.searchsorted(keys, query).clamp_(max=max(n - 1, 0))
    found = valid & (keys[pos] == query) if n else torch.zeros_like(valid)
    return torch.where(found, pos, torch.full_like(pos, n))


@dataclass
class SparseTensor:
    coords: torch.Tensor          # (N, 4) int64 [b, x, y, z], sorted by linear key, unique
    feats: torch.Tensor           # (N, C)
    resolution: int               # grid side at this level
    batch_size: int
    cache: dict = field(default_factory=dict, repr=False)  # kernel maps shared by same-coords tensors

    @classmethod
    def from_unsorted(cls, coords: torch.Tensor, feats: torch.Tensor, resolution: int, batch_size: int) -> "SparseTensor":
        keys = linear_keys(coords, resolution)
        order = torch.argsort(keys)
        if keys.numel() > 1 and bool((keys[order][1:] == keys[order][:-1]).any()):
            raise ValueError("duplicate voxel coordinates in a SparseTensor")
        return cls(coords[order], feats[order], resolution, batch_size)

    def with_feats(self, feats: torch.Tensor) -> "SparseTensor":
        return SparseTensor(self.coords, feats, self.resolution, self.batch_size, self.cache)

    @property
    def keys(self) -> torch.Tensor:
        if "keys" not in self.cache:
            self.cache["keys"] = linear_keys(self.coords, self.resolution)
        return self.cache["keys"]

    def neighbours(self) -> torch.Tensor:
        """(N, 27) index of each site's 3x3x3 neighbours (N = missing)."""
        if "nbr3" not in self.cache:
            off = _OFFSETS3.to(self.coords.device)
            q = self.coords[:, None, 1:] + off[None]                       # (N, 27, 3)
            valid = ((q >= 0) & (q < self.resolution)).all(-1)
            b = self.coords[:, None, :1].expand(-1, 27, 1)
            qk = linear_keys(torch.cat([b, q.clamp(0, self.resolution - 1)], -1).reshape(-1, 4), self.resolution)
            self.cache["nbr3"] = lookup(self.keys, qk, valid.reshape(-1)).reshape(-1, 27)
        return self.cache["nbr3"]

    def downsample_map(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Coarse coordinates (M, 4) of the /2 grid and (M, 8) indices of their children (N = missing)."""
        if "down" not in self.cache:
            r2 = self.resolution // 2
            parent = torch.cat([self.coords[:, :1], self.coords[:, 1:] // 2], 1)
            pk = torch.unique(linear_keys(parent, r2))                     # sorted
            pc = torch.stack([pk // r2 ** 3, (pk // r2 ** 2) % r2, (pk // r2) % r2, pk % r2], 1)
            off = _OFFSETS2.to(self.coords.device)
            q = pc[:, None, 1:] * 2 + off[None]                            # (M, 8, 3)
            b = pc[:, None, :1].expand(-1, 8, 1)
            qk = linear_keys(torch.cat([b, q], -1).reshape(-1, 4), self.resolution)
            valid = torch.ones_like(qk, dtype=torch.bool)
            self.cache["down"] = (pc, lookup(self.keys, qk, valid).reshape(-1, 8))
        return self.cache["down"]

    def to_dense(self) -> torch.Tensor:
        """(B, C, R, R, R) with zeros at inactive sites (for tests and debugging)."""
        r, c = self.resolution, self.feats.shape[1]
        out = self.feats.new_zeros(self.batch_size, r, r, r, c)
        b, x, y, z = self.coords.unbind(1)
        out[b, x, y, z] = self.feats
        return out.permute(0, 4, 1, 2, 3)


def _gather(feats: torch.Tensor, index: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
    """feats[index] with ``index == len(feats)`` reading a row of ``fill``: (..., C)."""
    pad = feats.new_full((1, feats.shape[1]), fill)
    return torch.cat([feats, pad], 0)[index]


class SubmanifoldConv3d(nn.Module):
    """3x3x3 convolution evaluated at the input's active sites only."""

    def __init__(self, c_in: int, c_out: int, bias: bool = True):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(27, c_in, c_out))
        self.bias = nn.Parameter(torch.zeros(c_out)) if bias else None
        nn.init.kaiming_uniform_(self.weight.view(27 * c_in, c_out).T, a=math.sqrt(5))

    def forward(self, x: SparseTensor) -> SparseTensor:
        cols = _gather(x.feats, x.neighbours())                            # (N, 27, Cin)
        out = cols.reshape(cols.shape[0], -1) @ self.weight.reshape(-1, self.weight.shape[2])
        if self.bias is not None:
            out = out + self.bias
        return x.with_feats(out)


class SparseStridedConv3d(nn.Module):
    """2x2x2 convolution with stride 2: one output per coarse cell that has an active child."""

    def __init__(self, c_in: int, c_out: int, bias: bool = True):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(8, c_in, c_out))
        self.bias = nn.Parameter(torch.zeros(c_out)) if bias else None
        nn.init.kaiming_uniform_(self.weight.view(8 * c_in, c_out).T, a=math.sqrt(5))

    def forward(self, x: SparseTensor) -> SparseTensor:
        pc, child = x.downsample_map()
        cols = _gather(x.feats, child)                                      # (M, 8, Cin)
        out = cols.reshape(cols.shape[0], -1) @ self.weight.reshape(-1, self.weight.shape[2])
        if self.bias is not None:
            out = out + self.bias
        return SparseTensor(pc, out, x.resolution // 2, x.batch_size)


class SparseMaxPool3d(nn.Module):
    """2x2x2 max pooling with stride 2 over the active children of each coarse cell."""

    def forward(self, x: SparseTensor) -> SparseTensor:
        pc, child = x.downsample_map()
        out = _gather(x.feats, child, fill=-math.inf).amax(1)               # (M, C)
        return SparseTensor(pc, out, x.resolution // 2, x.batch_size)


class SparseNorm(nn.Module):
    """BatchNorm over all active sites of the batch, or LayerNorm per site."""

    def __init__(self, channels: int, kind: str = "batch"):
        super().__init__()
        self.norm = nn.BatchNorm1d(channels) if kind == "batch" else nn.LayerNorm(channels)

    def forward(self, x: SparseTensor) -> SparseTensor:
        return x.with_feats(self.norm(x.feats))


class SparseResBlock(nn.Module):
    """conv-norm-relu-conv-norm + shortcut (1x1 projection when the width changes), relu."""

    def __init__(self, c_in: int, c_out: int, norm: str = "batch"):
        super().__init__()
        self.conv1, self.norm1 = SubmanifoldConv3d(c_in, c_out, bias=False), SparseNorm(c_out, norm)
        self.conv2, self.norm2 = SubmanifoldConv3d(c_out, c_out, bias=False), SparseNorm(c_out, norm)
        self.proj = nn.Linear(c_in, c_out, bias=False) if c_in != c_out else None

    def forward(self, x: SparseTensor) -> SparseTensor:
        h = self.norm1(self.conv1(x))
        h = self.norm2(self.conv2(h.with_feats(torch.relu(h.feats))))
        skip = x.feats if self.proj is None else self.proj(x.feats)
        return h.with_feats(torch.relu(h.feats + skip))
