"""GroupedLayout: the row formula, and every gather against its node-order meaning."""

import pytest
import torch

from sphgnn import mesh
from sphgnn.graph import sphere_graph
from sphgnn.nn import (
    GroupedLayout,
    MeshConv,
    MeshPool,
    MeshUnpool,
    OrientedMeshConv,
    SubdivNetConv,
)

# "north": equal classes (one batched product); "native": unequal ones, level 0 all one class
LABELLINGS = ["north", "native"]


def layout(level, labelling, grouped=True, parent=True):
    g = sphere_graph(level, labelling)
    coarse = sphere_graph(level - 1, labelling).orientation if parent and grouped else None
    return GroupedLayout(g.nbr, g.orientation if grouped else None, coarse, with_parent=parent), g


@pytest.mark.parametrize("labelling", LABELLINGS)
def test_pack_follows_the_row_formula_and_unpack_inverts_it(labelling):
    lay, g = layout(2, labelling, parent=False)
    batch, n = 3, g.num_nodes
    x = torch.randn(batch, n, 5)
    rows = lay.pack(x)
    sizes = torch.bincount(g.orientation, minlength=2)
    assert lay.sizes == tuple(sizes.tolist())
    for b in range(batch):
        for u in range(n):
            c = int(g.orientation[u])
            rank = int((g.orientation[:u] == c).sum())  # rank among the nodes of its class
            row = int(sizes[:c].sum()) * batch + b * int(sizes[c]) + rank
            assert torch.equal(rows[row], x[b, u])
    assert torch.equal(lay.unpack(rows, batch), x)
    # one class: the plain (sample, node) rows of a dense batch
    plain, _ = layout(2, labelling, grouped=False, parent=False)
    assert torch.equal(plain.pack(x), x.reshape(-1, 5))
    assert torch.equal(plain.unpack(plain.pack(x), batch), x)


@pytest.mark.parametrize("labelling", LABELLINGS)
@pytest.mark.parametrize("cls", [MeshConv, OrientedMeshConv])
def test_a_conv_on_the_layout_equals_the_conv_in_node_order(cls, labelling):
    for level in (0, 2):
        g = sphere_graph(level, labelling)
        grouped = cls is OrientedMeshConv
        lay = GroupedLayout(g.nbr, g.orientation if grouped else None)
        conv = cls(4, 3).double()
        x = torch.randn(3, g.num_nodes, 4, dtype=torch.float64, requires_grad=True)
        ref = conv(x, nbr=g.nbr, orientation=g.orientation)
        out = lay.unpack(conv(lay.pack(x), stencil=lay.stencil(3)), 3)
        torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)  # float64: summation order
        w = torch.randn_like(ref)
        g_ref = torch.autograd.grad((ref * w).sum(), [x, conv.lin.weight])
        g_out = torch.autograd.grad((out * w).sum(), [x, conv.lin.weight])
        for a, b in zip(g_ref, g_out):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-12)


@pytest.mark.parametrize("labelling", LABELLINGS)
@pytest.mark.parametrize("grouped", [True, False])
def test_pooling_and_unpooling_on_the_layout_equal_them_in_node_order(labelling, grouped):
    fine, _ = layout(2, labelling, grouped)
    coarse, _ = layout(1, labelling, grouped)
    batch = 2
    x = torch.randn(batch, mesh.num_faces(2), 3)
    pool = MeshPool("max")
    pooled = pool(fine.gather_children(fine.pack(x), batch))
    assert torch.equal(coarse.unpack(pooled, batch), pool(x))
    y = torch.randn(batch, mesh.num_faces(1), 3)
    unpooled = fine.gather_parents(coarse.pack(y), batch)
    assert torch.equal(fine.unpack(unpooled, batch), MeshUnpool("copy")(y))


def test_clear_errors():
    lay, g = layout(1, "north", parent=False)
    with pytest.raises(ValueError, match=r"x must have shape \[B, 80, C\]"):
        lay.pack(torch.randn(2, 81, 3))
    with pytest.raises(ValueError, match="without a parent level"):
        lay.gather_parents(torch.randn(40, 3), 2)
    with pytest.raises(ValueError, match="parent_orientation must be"):
        GroupedLayout(g.nbr, g.orientation, with_parent=True)
    with pytest.raises(ValueError, match=r"orientation must be an integer tensor of shape \[80\]"):
        GroupedLayout(g.nbr, g.orientation[:10])
    with pytest.raises(ValueError, match="nbr must be an integer tensor"):
        GroupedLayout(g.nbr.float())
    with pytest.raises(ValueError, match="nbr must hold node indices 0..79"):
        GroupedLayout(torch.where(g.nbr == 5, -1, g.nbr))


def test_a_flat_stencil_refuses_node_order_features():
    lay, g = layout(1, "north", parent=False)
    conv = OrientedMeshConv(3, 2)
    with pytest.raises(ValueError, match=r"takes the layout's rows \[160, C\].*GroupedLayout.pack"):
        conv(torch.randn(2, 80, 3), stencil=lay.stencil(2))


@pytest.mark.parametrize("labelling", LABELLINGS)
@pytest.mark.parametrize("cls", [MeshConv, OrientedMeshConv, SubdivNetConv])
def test_chunked_inference_equals_the_one_gather_path(cls, labelling, monkeypatch):
    from sphgnn import backend
    from sphgnn.nn import conv as conv_module

    g = sphere_graph(2, labelling)
    grouped = cls is OrientedMeshConv
    lay = GroupedLayout(g.nbr, g.orientation if grouped else None)
    x = lay.pack(torch.randn(3, g.num_nodes, 4, dtype=torch.float64))
    chunked, calls = conv_module.OrderedNeighbourConv._chunked, []
    monkeypatch.setattr(
        conv_module.OrderedNeighbourConv,
        "_chunked",
        lambda self, *args: calls.append(1) or chunked(self, *args),
    )
    for bias in (True, False):
        conv = cls(4, 5, bias=bias).double()
        stencil = lay.stencil(3)
        with torch.no_grad():
            monkeypatch.setattr(backend, "chunk_rows", 0)
            whole = conv(x, stencil=stencil)
            monkeypatch.setattr(backend, "chunk_rows", 7)  # a partial chunk in every class
            torch.testing.assert_close(conv(x, stencil=stencil), whole, rtol=0, atol=1e-12)
        assert calls  # the chunks ran
        calls.clear()
        out = conv(x.requires_grad_(), stencil=stencil)  # with autograd: the one-gather path
        assert not calls and out.requires_grad
        x = x.detach()


@pytest.mark.parametrize("grouped", [True, False])
def test_the_gather_backward_equals_autograds_scatter_and_runs_instead_of_it(grouped, monkeypatch):
    from sphgnn import backend
    from sphgnn.nn import functional
    from sphgnn.runtime import build_model, example_input, load_config

    kernel = "oriented" if grouped else "mesh"
    config = load_config(
        None,
        ["model.mr=3", "model.tr=1", "model.width=0.125", "model.num_pools=2"]
        + ["data.height=32", "data.width=64", f"model.kernel={kernel}"],
    )
    torch.manual_seed(0)
    model = build_model(config)
    x = example_input(config, 3)

    def gradients(mode):  # the stencils gathered (not fused with the product): their gathers too
        model.zero_grad()
        with backend.switches(gather_backward=mode, stencil_linear="composed"):
            sum((o * o).sum() for o in model(x)).backward()
        return [p.grad.clone() for p in model.parameters()]

    reference = gradients("scatter")
    calls = []
    backward = functional._GatherRows.backward
    monkeypatch.setattr(
        functional._GatherRows,
        "backward",
        staticmethod(lambda ctx, g: calls.append(1) or backward(ctx, g)),
    )
    fast = gradients("gather")
    assert calls  # the gather backward ran (stencils, pooling, unpooling, packing)
    for a, b in zip(fast, reference):  # the same sums in the same order: equal to the last bit
        assert torch.equal(a, b)
    calls.clear()
    with backend.switches(gather_backward_max_channels=0, kernel_gather_backward_max_channels=0):
        gradients("auto")  # every feature wider than the limits: autograd's scatter
    assert not calls
    gradients("auto")  # the tiny model's features are all narrower than the default limit
    assert calls


def test_gather_rows_backward_is_the_adjoint_of_the_gather():
    from sphgnn.nn.functional import gather_inverse, gather_rows

    torch.manual_seed(1)
    index = torch.cat([torch.randperm(6) for _ in range(4)])  # every row read 4 times
    inverse = gather_inverse(index, 6)
    x = torch.randn(6, 3, dtype=torch.double, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: gather_rows(t, index, inverse), (x,))
    y = torch.randn(24, 3, dtype=torch.double)
    (grad,) = torch.autograd.grad((gather_rows(x, index, inverse) * y).sum(), x)
    expected = torch.zeros(6, 3, dtype=torch.double).index_add_(0, index, y)
    torch.testing.assert_close(grad, expected)  # <G x, y> = <x, G^T y>
    assert gather_inverse(index[:-1], 6) is None  # rows read unequally often: no inverse
    assert gather_inverse(torch.tensor([0, 0, 1, 1]), 3) is None  # a row never read
