"""Pooling along the hierarchy: reshape and scatter paths, ties, unpooling."""

import pytest
import torch

from sphgnn import mesh
from sphgnn.graph import SphereHierarchy
from sphgnn.nn import MeshPool, MeshUnpool


@pytest.mark.parametrize("reduce", ["max", "mean"])
def test_reshape_and_scatter_paths_agree(reduce):
    h = SphereHierarchy(3)
    x = torch.randn(1280, 5, requires_grad=True)
    pool = MeshPool(reduce)
    a = pool(x)
    b = pool(x, h.cluster(3), num_clusters=320)
    assert a.shape == (320, 5)
    torch.testing.assert_close(a, b)
    ref = x.view(320, 4, 5).amax(1) if reduce == "max" else x.view(320, 4, 5).mean(1)
    torch.testing.assert_close(a, ref)
    (ga,) = torch.autograd.grad(a.sum(), x)
    (gb,) = torch.autograd.grad(b.sum(), x)
    torch.testing.assert_close(ga, gb)


def test_dense_batch_pools_each_sphere():
    x = torch.randn(3, 320, 4)
    out = MeshPool()(x)
    assert out.shape == (3, 80, 4)
    torch.testing.assert_close(out[1], MeshPool()(x[1]))


@pytest.mark.parametrize("use_cluster", [False, True])
def test_max_pool_passes_the_whole_gradient_when_children_tie(use_cluster):
    x = torch.zeros(80, 3, requires_grad=True)  # all zero, as after a ReLU
    pool = MeshPool("max")
    out = pool(x, torch.arange(80) // 4, 20) if use_cluster else pool(x)
    (grad,) = torch.autograd.grad(out.sum(), x)
    torch.testing.assert_close(grad.view(20, 4, 3).sum(1), torch.ones(20, 3))
    # torch's native scatter_reduce would not:
    # it hands each tied child 1/5 (counting the absent self)
    native = torch.zeros(20, 3).scatter_reduce(
        0, (torch.arange(80) // 4)[:, None].expand(-1, 3), x, "amax", include_self=False
    )
    (g2,) = torch.autograd.grad(native.sum(), x)
    assert not torch.allclose(g2.view(20, 4, 3).sum(1), torch.ones(20, 3))


def test_unpool_after_pool_reproduces_a_piecewise_constant_signal():
    parent = torch.randn(2, 80, 6)
    fine = MeshUnpool()(parent)  # each parent copied to its 4 children
    assert fine.shape == (2, 320, 6)
    torch.testing.assert_close(fine.view(2, 80, 4, 6), parent[:, :, None].expand(-1, -1, 4, -1))
    for reduce in ("max", "mean"):
        torch.testing.assert_close(MeshUnpool()(MeshPool(reduce)(fine)), fine)
    h = SphereHierarchy(2)
    torch.testing.assert_close(MeshUnpool()(parent[0], h.cluster(2)), fine[0])


def test_smooth_unpool_keeps_constants_and_interpolates_linear_signals():
    level = 4
    unpool = MeshUnpool("smooth", level)
    assert not dict(unpool.state_dict())  # stencil buffers are not saved
    const = torch.full((2, 20 * 4**level, 3), 2.5)
    torch.testing.assert_close(unpool(const), torch.full((2, 20 * 4 ** (level + 1), 3), 2.5))
    a = torch.tensor([0.3, -0.5, 0.8])
    coarse = torch.tensor(mesh.face_centers(level), dtype=torch.float32) @ a
    fine = torch.tensor(mesh.face_centers(level + 1), dtype=torch.float32) @ a
    smooth_err = (unpool(coarse[:, None])[:, 0] - fine).abs().max()
    copy_err = (MeshUnpool()(coarse[:, None])[:, 0] - fine).abs().max()
    assert smooth_err < copy_err / 20
    x = torch.randn(20, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(MeshUnpool("smooth", 0), (x,))
    # float64 is exact: the weights are held in float64
    # (float32 weights kept a constant to 7.8e-8 only)
    const64 = torch.full((20 * 4**level, 1), 2.5, dtype=torch.float64)
    assert (unpool(const64) - 2.5).abs().max() < 1e-13


def test_bad_input():
    with pytest.raises(ValueError, match="reduce must be 'max' or 'mean'"):
        MeshPool("sum")
    with pytest.raises(ValueError, match="divisible by 4"):
        MeshPool()(torch.randn(10, 3))
    with pytest.raises(ValueError, match="cluster"):
        MeshPool()(torch.randn(8, 3), torch.arange(4))
    with pytest.raises(ValueError, match="needs the icosphere level"):
        MeshUnpool("smooth")
    with pytest.raises(ValueError, match="expects 80 faces"):
        MeshUnpool("smooth", 1)(torch.randn(20, 3))


def test_the_traceable_max_equals_scatter_max_and_gives_each_cluster_one_gradient():
    from torch_scatter import scatter_max

    from sphgnn.nn.pool import first_max

    torch.manual_seed(0)
    cluster = torch.randint(0, 6, (40,))
    cluster[cluster == 5] = 4  # cluster 5 stays empty: it reads 0
    x = torch.randn(40, 3).round()  # rounded: many tied maxima
    x.requires_grad_()
    out = first_max(x, cluster, 7)
    torch.testing.assert_close(out, scatter_max(x.detach(), cluster, dim=0, dim_size=7)[0])
    assert torch.equal(out[5:], torch.zeros(2, 3))
    (grad,) = torch.autograd.grad(out.sum(), x)
    per_cluster = torch.zeros(7, 3).index_add_(0, cluster, grad)
    present = torch.bincount(cluster, minlength=7) > 0
    assert torch.equal(per_cluster[present], torch.ones(int(present.sum()), 3))  # one row takes it
    assert set(grad.unique().tolist()) <= {0.0, 1.0}
    leaf = x.detach().requires_grad_()  # the same winner among ties as scatter_max's
    (theirs,) = torch.autograd.grad(scatter_max(leaf, cluster, dim=0, dim_size=7)[0].sum(), leaf)
    assert torch.equal(grad, theirs)
    torch.testing.assert_close(MeshPool("max")(x, cluster, 7), out)  # what MeshPool runs
    poisoned = torch.tensor([[1.0], [float("nan")], [2.0], [3.0]])
    pooled = first_max(poisoned, torch.tensor([0, 0, 1, 1]), 2)
    assert torch.isnan(pooled[0]).all() and pooled[1].item() == 3.0  # as the reshape path
    assert torch.isnan(MeshPool("max")(poisoned)[0]).all()


@pytest.mark.slow
def test_max_pool_over_a_cluster_compiles_without_a_graph_break():
    torch._dynamo.reset()
    pool = MeshPool("max")
    cluster = torch.arange(64) // 4
    x = torch.randn(64, 5)
    compiled = torch.compile(pool, fullgraph=True)  # fullgraph: a break would raise
    torch.testing.assert_close(compiled(x, cluster, 16), pool(x, cluster, 16))
