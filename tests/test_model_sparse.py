"""Sparse convolution equals its dense torch counterpart at the active sites; gradients flow."""
import torch
import torch.nn.functional as F

from arcpro_geo.model.sparse import SparseMaxPool3d, SparseStridedConv3d, SparseTensor, SubmanifoldConv3d

torch.manual_seed(0)


def random_sparse(B=2, R=8, C=3, density=0.2, seed=0):
    g = torch.Generator().manual_seed(seed)
    active = torch.rand(B, R, R, R, generator=g) < density
    coords = torch.nonzero(active)                       # (N, 4) b, x, y, z
    perm = torch.randperm(len(coords), generator=g)      # unsorted input order
    feats = torch.randn(len(coords), C, generator=g, dtype=torch.float64)
    return SparseTensor.from_unsorted(coords[perm], feats[perm], R, B), active


def at_sites(dense, coords):
    b, x, y, z = coords.unbind(1)
    return dense.permute(0, 2, 3, 4, 1)[b, x, y, z]


def test_submanifold_equals_dense_conv_at_active_sites():
    x, _ = random_sparse(C=3)
    conv = SubmanifoldConv3d(3, 5).double()
    w = conv.weight.detach().view(3, 3, 3, 3, 5).permute(4, 3, 0, 1, 2)   # (Cout, Cin, kx, ky, kz)
    ref = F.conv3d(x.to_dense(), w, conv.bias.detach(), padding=1)
    out = conv(x)
    assert torch.equal(out.coords, x.coords)
    torch.testing.assert_close(out.feats, at_sites(ref, x.coords), rtol=1e-10, atol=1e-10)


def test_strided_conv_and_max_pool_equal_dense():
    x, active = random_sparse(C=4, seed=1)
    conv = SparseStridedConv3d(4, 6).double()
    w = conv.weight.detach().view(2, 2, 2, 4, 6).permute(4, 3, 0, 1, 2)
    ref = F.conv3d(x.to_dense(), w, conv.bias.detach(), stride=2)
    out = conv(x)
    coarse = F.max_pool3d(active[:, None].double(), 2)[:, 0] > 0
    assert torch.equal(out.coords, torch.nonzero(coarse))              # every coarse cell with a child
    torch.testing.assert_close(out.feats, at_sites(ref, out.coords), rtol=1e-10, atol=1e-10)

    dense = x.to_dense().masked_fill(~active[:, None], -torch.inf)
    pooled = SparseMaxPool3d()(x)
    torch.testing.assert_close(pooled.feats, at_sites(F.max_pool3d(dense, 2), pooled.coords))


def test_edges_of_the_grid_and_empty_neighbourhoods():
    coords = torch.tensor([[0, 0, 0, 0], [0, 7, 7, 7], [1, 3, 3, 3]])
    x = SparseTensor.from_unsorted(coords, torch.ones(3, 2, dtype=torch.float64), 8, 2)
    conv = SubmanifoldConv3d(2, 1).double()
    centre = conv.weight.detach()[13]                                  # offset (0, 0, 0)
    expect = torch.ones(3, 2, dtype=torch.float64) @ centre + conv.bias.detach()
    torch.testing.assert_close(conv(x).feats, expect)                  # isolated sites see only themselves


def test_gradients_flow_to_features_and_weights():
    x, _ = random_sparse(C=3, seed=2)
    feats = x.feats.clone().requires_grad_(True)
    conv, pool = SubmanifoldConv3d(3, 4).double(), SparseMaxPool3d()
    y = pool(conv(x.with_feats(feats)))
    y.feats.pow(2).sum().backward()
    assert feats.grad is not None and feats.grad.abs().sum() > 0
    assert conv.weight.grad.abs().sum() > 0


def test_deterministic():
    x, _ = random_sparse(C=3, seed=3)
    conv = SubmanifoldConv3d(3, 4).double()
    assert torch.equal(conv(x).feats, conv(x).feats)
