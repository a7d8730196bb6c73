"""MeshConv / SubdivNetConv against the formula, invariances, batching, gradients, PyG
composition."""

import math

import pytest
import torch
from torch_geometric.data import Batch, Data
from torch_geometric.nn import GCNConv, Sequential

from sphgnn.graph import sphere_graph
from sphgnn.nn import MeshConv, OrientedMeshConv, SubdivNetConv, build_stencil
from sphgnn.nn.stencil import validate_slots


def random_slot_graph(num_nodes=25, p=0.7, seed=0):
    """A graph with at most one incoming edge per (node, slot), edges in random order."""
    g = torch.Generator().manual_seed(seed)
    src, dst, typ = [], [], []
    for i in range(num_nodes):
        for k in range(3):
            if torch.rand(1, generator=g).item() < p:
                src.append(int(torch.randint(num_nodes, (1,), generator=g)))
                dst.append(i)
                typ.append(k)
    perm = torch.randperm(len(src), generator=g)
    edge_index = torch.tensor([src, dst])[:, perm]
    return edge_index, torch.tensor(typ)[perm]


@pytest.mark.parametrize("seed", [0, 1])
def test_mesh_conv_matches_the_formula_on_random_graphs(seed, naive_mesh_conv):
    torch.manual_seed(seed)
    edge_index, edge_type = random_slot_graph(seed=seed)
    conv = MeshConv(4, 3).double()
    x = torch.randn(25, 4, dtype=torch.float64)
    torch.testing.assert_close(
        conv(x, edge_index, edge_type),
        naive_mesh_conv(conv, x, edge_index, edge_type),
        rtol=1e-12,
        atol=1e-12,
    )


def test_mesh_conv_matches_the_formula_on_sphere_graphs_both_paths(naive_mesh_conv):
    g = sphere_graph(1)
    conv = MeshConv(3, 2).double()
    x = torch.randn(g.num_nodes, 3, dtype=torch.float64)
    ref = naive_mesh_conv(conv, x, g.edge_index, g.edge_type)
    torch.testing.assert_close(conv(x, g.edge_index, g.edge_type), ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(conv(x, nbr=g.nbr), ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("cls", [MeshConv, SubdivNetConv])
def test_fast_and_generic_paths_agree_forward_and_backward(cls):
    g = sphere_graph(3)
    conv = cls(8, 6)
    x = torch.randn(g.num_nodes, 8, requires_grad=True)
    a = conv(x, g.edge_index, g.edge_type)
    ga = torch.autograd.grad(a.square().sum(), [x, conv.lin.weight])
    b = conv(x, nbr=g.nbr)
    gb = torch.autograd.grad(b.square().sum(), [x, conv.lin.weight])
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    for u, v in zip(ga, gb):
        torch.testing.assert_close(u, v, rtol=1e-5, atol=1e-6)


def test_edge_order_does_not_matter_but_slot_labels_do():
    g = sphere_graph(2)
    conv = MeshConv(5, 4)
    x = torch.randn(g.num_nodes, 5)
    out = conv(x, g.edge_index, g.edge_type)
    perm = torch.randperm(g.edge_index.size(1))
    torch.testing.assert_close(conv(x, g.edge_index[:, perm], g.edge_type[perm]), out)
    rotated = (g.edge_type + 1) % 3
    # O(1) apart, far beyond any rounding: the slots matter
    assert not torch.allclose(conv(x, g.edge_index, rotated), out, atol=1e-3)


def test_subdivnet_kernel_is_invariant_to_cyclic_slot_shifts():
    g = sphere_graph(2)
    conv = SubdivNetConv(5, 4)
    x = torch.randn(g.num_nodes, 5)
    out = conv(x, nbr=g.nbr)
    torch.testing.assert_close(conv(x, nbr=g.nbr.roll(1, dims=1)), out, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(conv(x, nbr=g.nbr.flip(1)), out, rtol=1e-5, atol=1e-5)
    # ... and matches its formula
    n = x[g.nbr]
    feats = torch.cat(
        [x, n.sum(1), (n.roll(-1, 1) - n).abs().sum(1), (x[:, None] - n).abs().sum(1)], 1
    )
    torch.testing.assert_close(out, conv.lin(feats))


def test_relabelling_nodes_commutes_with_the_conv():
    edge_index, edge_type = random_slot_graph(30, seed=3)
    conv = MeshConv(4, 4)
    x = torch.randn(30, 4)
    p = torch.randperm(30)  # node i becomes p[i]
    x2 = torch.empty_like(x)
    x2[p] = x
    out2 = conv(x2, p[edge_index], edge_type)
    torch.testing.assert_close(out2[p], conv(x, edge_index, edge_type))


def test_batched_equals_one_by_one():
    graphs = [sphere_graph(2) for _ in range(3)]
    for g in graphs:
        g.x = torch.randn(g.num_nodes, 4)
    batch = Batch.from_data_list(graphs)
    conv = MeshConv(4, 3)
    single = torch.cat([conv(g.x, g.edge_index, g.edge_type) for g in graphs])
    torch.testing.assert_close(conv(batch.x, batch.edge_index, batch.edge_type), single)
    torch.testing.assert_close(conv(batch.x, nbr=batch.nbr), single)
    dense = torch.stack([g.x for g in graphs])  # [B, F, C] sharing one nbr
    torch.testing.assert_close(conv(dense, nbr=graphs[0].nbr).reshape(-1, 3), single)


def test_gradcheck():
    edge_index, edge_type = random_slot_graph(8, seed=5)
    for cls in (MeshConv, SubdivNetConv):
        conv = cls(3, 2).double()
        x = torch.randn(8, 3, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda t: conv(t, edge_index, edge_type), (x,))
    g = sphere_graph(0)
    conv = MeshConv(2, 2).double()
    x = torch.randn(20, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: conv(t, nbr=g.nbr), (x,))


def test_composes_with_gcnconv_in_pyg_sequential():
    edge_index, edge_type = random_slot_graph(12, seed=7)
    data = Data(x=torch.randn(12, 6), edge_index=edge_index, edge_type=edge_type)
    model = Sequential(
        "x, edge_index, edge_type",
        [
            (GCNConv(6, 8), "x, edge_index -> x"),
            torch.nn.ReLU(),
            (MeshConv(8, 5), "x, edge_index, edge_type -> x"),
        ],
    )
    out = model(data.x, data.edge_index, data.edge_type)
    assert out.shape == (12, 5)
    out.sum().backward()
    assert model[2].lin.weight.grad is not None


def test_repr_and_reset_parameters():
    conv = MeshConv(16, 32, bias=False)
    assert repr(conv) == "MeshConv(16, 32)" and conv.bias is None
    w = conv.lin.weight.detach().clone()
    conv.reset_parameters()
    assert not torch.equal(w, conv.lin.weight)
    assert repr(SubdivNetConv(2, 3)) == "SubdivNetConv(2, 3)"


@pytest.mark.parametrize("cls", [MeshConv, OrientedMeshConv, SubdivNetConv])
def test_glorot_init_is_pyg_s_rgcn_init_per_slot_and_zero_bias(cls):
    from torch_geometric.nn import RGCNConv

    c_in, c_out = 48, 80
    torch.manual_seed(0)
    conv = cls(c_in, c_out, init="glorot")
    bound = math.sqrt(6.0 / (c_in + c_out))  # PyG's glorot of each [C_in, C_out] relation
    rgcn = RGCNConv(c_in, c_out, num_relations=3)
    for ours, theirs in ((conv.lin.weight, rgcn.weight), (conv.lin.weight, rgcn.root)):
        assert float(ours.abs().max()) <= bound and float(theirs.abs().max()) <= bound
        # uniform on [-bound, bound]: std bound / sqrt(3), as PyG's (within sampling error)
        assert float(ours.std()) == pytest.approx(bound / math.sqrt(3), rel=0.03)
        assert float(theirs.std()) == pytest.approx(float(ours.std()), rel=0.05)
    assert torch.equal(conv.lin.bias, torch.zeros_like(conv.lin.bias))
    default = cls(c_in, c_out)  # torch's Linear: bound 1 / sqrt(4 C_in), a non-zero bias
    assert float(default.lin.weight.abs().max()) <= 1 / math.sqrt(4 * c_in) < bound / 2
    assert bool(default.lin.bias.ne(0).all())
    with torch.no_grad():
        conv.lin.weight.fill_(1.0)
        conv.lin.bias.fill_(1.0)
    conv.reset_parameters()  # applies the layer's own init again
    assert float(conv.lin.weight.abs().max()) <= bound and not conv.lin.bias.any()
    lazy = cls(-1, c_out, init="glorot")  # sized by its first input, then initialised
    g = sphere_graph(1)
    lazy(torch.randn(g.num_nodes, c_in), nbr=g.nbr, orientation=g.orientation)
    assert float(lazy.lin.weight.std()) == pytest.approx(bound / math.sqrt(3), rel=0.03)
    assert not lazy.lin.bias.any()
    loaded = cls(-1, c_out, init="glorot")  # weights loaded before the first input: kept
    loaded.load_state_dict(lazy.state_dict())
    loaded(torch.randn(g.num_nodes, c_in), nbr=g.nbr, orientation=g.orientation)
    assert torch.equal(loaded.lin.weight, lazy.lin.weight)
    assert repr(conv).endswith("init='glorot')")
    with pytest.raises(ValueError, match="init must be one of"):
        cls(2, 3, init="xavier")


def test_bad_input():
    g = sphere_graph(1)
    conv = MeshConv(4, 2)
    with pytest.raises(ValueError, match="x must have 4 channels"):
        conv(torch.randn(80, 3), nbr=g.nbr)
    with pytest.raises(ValueError, match="at most one incoming edge per slot"):
        conv(
            torch.randn(80, 4),
            torch.cat([g.edge_index, g.edge_index[:, :1]], 1),
            torch.cat([g.edge_type, g.edge_type[:1]]),
        )
    with pytest.raises(ValueError, match="edge_type must hold slots 0, 1 or 2"):
        conv(torch.randn(80, 4), g.edge_index, g.edge_type + 1)
    with pytest.raises(ValueError, match="needs edge_index and edge_type, or nbr"):
        conv(torch.randn(80, 4), g.edge_index)
    with pytest.raises(ValueError, match=r"nbr must be an integer tensor of shape \[N, 3\]"):
        conv(torch.randn(80, 4), nbr=g.edge_index)
    with pytest.raises(ValueError, match="one row per node"):
        conv(torch.randn(81, 4), nbr=g.nbr)


# ------------------------------------------------------------------------- orientation-aware kernel


def test_oriented_conv_matches_the_formula_with_per_class_weights(naive_mesh_conv):
    torch.manual_seed(0)
    edge_index, edge_type = random_slot_graph(seed=4)
    orientation = torch.randint(0, 2, (25,))
    conv = OrientedMeshConv(4, 3).double()
    assert conv.weight.shape == (2, 4, 3, 4) and conv.bias.shape == (2, 3)
    x = torch.randn(25, 4, dtype=torch.float64)
    ref = naive_mesh_conv(conv, x, edge_index, edge_type, orientation)
    torch.testing.assert_close(
        conv(x, edge_index, edge_type, orientation=orientation), ref, rtol=1e-12, atol=1e-12
    )
    # the two classes really have their own weights: flipping every class changes every output
    flipped = conv(x, edge_index, edge_type, orientation=1 - orientation)
    assert (flipped - ref).abs().amin(dim=1).min() > 0


@pytest.mark.parametrize("labelling", ["canonical", "north"])
def test_oriented_fast_and_generic_paths_agree(labelling):
    g = sphere_graph(3, labelling)
    conv = OrientedMeshConv(8, 6).double()
    x = torch.randn(g.num_nodes, 8, dtype=torch.float64, requires_grad=True)
    a = conv(x, g.edge_index, g.edge_type, orientation=g.orientation)
    ga = torch.autograd.grad(a.square().sum(), [x, conv.lin.weight])
    b = conv(x, nbr=g.nbr, orientation=g.orientation)
    gb = torch.autograd.grad(b.square().sum(), [x, conv.lin.weight])
    torch.testing.assert_close(a, b, rtol=0, atol=1e-12)  # float64: only summation order differs
    for u, v in zip(ga, gb):
        torch.testing.assert_close(u, v, rtol=0, atol=1e-12)
    stencil = build_stencil(g.nbr, g.orientation)
    assert stencil.sizes == tuple(torch.bincount(g.orientation).tolist())
    dense = x.detach().unsqueeze(0).repeat(2, 1, 1)  # [B, F, C] sharing one precomputed stencil
    torch.testing.assert_close(conv(dense, stencil=stencil)[1], a.detach(), rtol=0, atol=1e-12)
    conv32 = OrientedMeshConv(8, 6)
    torch.testing.assert_close(
        conv32(x.detach().float(), g.edge_index, g.edge_type, orientation=g.orientation),
        conv32(x.detach().float(), stencil=stencil),
        rtol=0,
        atol=1e-6,
    )


@pytest.mark.parametrize("labelling", ["canonical", "north"])  # unequal and equal classes
@pytest.mark.parametrize("cls", [MeshConv, OrientedMeshConv, SubdivNetConv])
def test_leading_dims_on_the_fast_path_equal_one_sample_at_a_time(cls, labelling):
    g = sphere_graph(2, labelling)
    conv = cls(4, 3).double()
    stencil = build_stencil(g.nbr, g.orientation)
    x = torch.randn(2, 3, g.num_nodes, 4, dtype=torch.float64)
    out = conv(x, stencil=stencil)
    assert out.shape == (2, 3, g.num_nodes, 3)
    for i in range(2):
        for j in range(3):
            one = conv(x[i, j], g.edge_index, g.edge_type, orientation=g.orientation)
            torch.testing.assert_close(out[i, j], one, rtol=0, atol=1e-12)


def test_oriented_conv_on_a_pyg_batch_equals_one_by_one():
    graphs = [sphere_graph(2, "north") for _ in range(3)]
    xs = [torch.randn(g.num_nodes, 4) for g in graphs]
    batch = Batch.from_data_list(
        [
            Data(
                x=x,
                **{k: g[k] for k in ("edge_index", "edge_type", "nbr", "orientation")},
                num_nodes=g.num_nodes,
            )
            for x, g in zip(xs, graphs)
        ]
    )
    conv = OrientedMeshConv(4, 3)
    single = torch.cat(
        [conv(x, g.edge_index, g.edge_type, orientation=g.orientation) for x, g in zip(xs, graphs)]
    )
    torch.testing.assert_close(
        conv(batch.x, batch.edge_index, batch.edge_type, orientation=batch.orientation),
        single,
        rtol=0,
        atol=1e-6,
    )


def _ramp_response(kernel_cls, labelling, level=4):
    """A vertical difference filter on the height ramp h = -z: "the neighbour below minus me" for
    upright faces (slot 0 lies below them on north frames); for inverted faces, whose stencil is
    turned by 180 degrees, the same filter reads "me minus the neighbour above" (slot 0 above)."""
    g = sphere_graph(level, labelling)
    conv = kernel_cls(1, 1, bias=False).double()
    with torch.no_grad():
        w = conv.lin.weight.view(conv.num_orientations, 4)
        w.zero_()
        w[0, 0], w[0, 1] = -1.0, 1.0
        if conv.num_orientations == 2:
            w[1, 0], w[1, 1] = 1.0, -1.0
    x = -g.pos[:, 2:].double()  # height: up is -z
    out = conv(x, g.edge_index, g.edge_type, orientation=g.orientation)[:, 0]
    away = g.pos[:, 2].abs() < 0.9  # the gradient of the height vanishes at the poles
    return out[away], g.orientation[away]


def test_a_directional_filter_keeps_its_sign_on_both_orientations_only_with_the_oriented_kernel():
    out, cls = _ramp_response(OrientedMeshConv, "north")
    assert (out < 0).all()  # every face: the height falls downwards
    shared, cls = _ramp_response(MeshConv, "north")
    assert (shared[cls == 0] < 0).float().mean() > 0.99 and (
        shared[cls == 1] > 0
    ).float().mean() > 0.99
    # canonical frames: the classes get their own weights,
    # but up differs from base face to base face
    canonical, _ = _ramp_response(OrientedMeshConv, "canonical")
    assert 0.2 < (canonical < 0).float().mean() < 0.8


def test_oriented_conv_needs_the_orientation():
    g = sphere_graph(1)
    conv = OrientedMeshConv(4, 2)
    x = torch.randn(80, 4)
    with pytest.raises(ValueError, match="pass orientation"):
        conv(x, g.edge_index, g.edge_type)
    with pytest.raises(ValueError, match="pass orientation"):
        conv(x, nbr=g.nbr)
    with pytest.raises(ValueError, match="must be built with orientation"):
        conv(x, stencil=build_stencil(g.nbr))
    with pytest.raises(ValueError, match=r"orientation must be an integer tensor of shape \[N\]"):
        build_stencil(g.nbr, g.orientation.float())
    with pytest.raises(ValueError, match="orientation must hold classes 0..1"):
        build_stencil(g.nbr, g.orientation + 1)
    with pytest.raises(ValueError, match="num_orientations must be 1 or 2"):
        MeshConv(4, 2, num_orientations=3)
    assert repr(conv) == "OrientedMeshConv(4, 2, num_orientations=2)"
    # the shared kernel accepts (and ignores) an orientation, and runs on a grouped stencil too
    shared = MeshConv(4, 2)
    torch.testing.assert_close(
        shared(x, stencil=build_stencil(g.nbr, g.orientation)), shared(x, nbr=g.nbr)
    )


# ----------------------------------------------------------------------------- PyG conventions


@pytest.mark.parametrize("cls", [MeshConv, OrientedMeshConv, SubdivNetConv])
def test_both_paths_compile_without_graph_breaks(cls):
    import torch._dynamo as dynamo

    g = sphere_graph(2, "north")
    conv = cls(4, 3, check_slots=False)  # slots validated where the graph was built: no host sync
    stencil = build_stencil(g.nbr, g.orientation)
    x = torch.randn(g.num_nodes, 4)
    for fn in (
        lambda t: conv(t, stencil=stencil),
        lambda t: conv(t, g.edge_index, g.edge_type, orientation=g.orientation),
    ):
        dynamo.reset()
        assert dynamo.explain(fn)(x).graph_break_count == 0
    dynamo.reset()
    checked = cls(
        4, 3
    )  # the default checks the slots on every generic call: that reads tensor values
    assert (
        dynamo.explain(lambda t: checked(t, g.edge_index, g.edge_type, orientation=g.orientation))(
            x
        ).graph_break_count
        > 0
    )


def test_edge_index_tensors_and_the_slot_validator():
    from torch_geometric import EdgeIndex

    g = sphere_graph(2)
    conv = MeshConv(4, 3)
    x = torch.randn(g.num_nodes, 4)
    ei = EdgeIndex(g.edge_index, sparse_size=(g.num_nodes, g.num_nodes))
    torch.testing.assert_close(conv(x, ei, g.edge_type), conv(x, nbr=g.nbr))
    validate_slots(g.edge_index, g.edge_type, g.num_nodes)  # valid: no error
    with pytest.raises(ValueError, match="at most one incoming edge per slot"):
        validate_slots(g.edge_index, g.edge_type // 3, g.num_nodes)


def test_unsupported_pyg_options_and_inputs_are_one_line_errors():
    g = sphere_graph(1)
    x = torch.randn(80, 4)
    conv = MeshConv(4, 2)
    with pytest.raises(ValueError, match="aggr must be 'sum', got 'mean'"):
        MeshConv(4, 2, aggr="mean")
    with pytest.raises(ValueError, match="flow must be 'source_to_target'"):
        OrientedMeshConv(4, 2, flow="target_to_source")
    with pytest.raises(ValueError, match="a sparse adjacency carries no slots"):
        conv(x, g.edge_index.to_sparse(), g.edge_type)
    with pytest.raises(ValueError, match=r"bipartite \(x_src, x_dst\) input is not supported"):
        conv((x, x), g.edge_index, g.edge_type)
    with pytest.raises(ValueError, match="edge_type must be an integer tensor"):
        conv(x, g.edge_index, g.edge_type.float())
    with pytest.raises(ValueError, match=r"nbr must hold node indices 0..79"):
        conv(x, nbr=g.nbr.clamp_max(78) - 1)


def test_class_linear_is_each_block_times_its_weights_with_exact_gradients():
    from sphgnn.nn.functional import class_linear

    torch.manual_seed(0)
    h = torch.randn(6, 5, dtype=torch.float64, requires_grad=True)
    lin = torch.nn.Linear(5, 2 * 3).double()
    out = class_linear(h, lin.weight, lin.bias, 2)
    w, b = lin.weight.view(2, 3, 5), lin.bias.view(2, 3)
    ref = torch.cat([h[:3] @ w[0].T + b[0], h[3:] @ w[1].T + b[1]])
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)
    assert torch.autograd.gradcheck(
        lambda t, weight, bias: class_linear(t, weight, bias, 2), (h, lin.weight, lin.bias)
    )
    assert torch.autograd.gradcheck(lambda t, weight: class_linear(t, weight, None, 3), (h, w[0]))
    with pytest.raises(ValueError, match="divisible by 4"):
        class_linear(h, lin.weight, None, 4)


def test_class_linear_under_autocast_computes_in_bfloat16_and_returns_float32_gradients():
    from sphgnn.nn.functional import class_linear

    torch.manual_seed(0)
    h = torch.randn(64, 32, requires_grad=True)
    lin = torch.nn.Linear(32, 2 * 16)
    ref = class_linear(h, lin.weight, lin.bias, 2)
    g_ref = torch.autograd.grad(ref.square().sum(), [h, lin.weight, lin.bias])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = class_linear(h, lin.weight, lin.bias, 2)
    assert out.dtype == torch.bfloat16
    grads = torch.autograd.grad(out.float().square().sum(), [h, lin.weight, lin.bias])
    for g, r in zip(grads, g_ref):
        assert g.dtype == torch.float32
        torch.testing.assert_close(g, r, rtol=0.05, atol=0.05 * float(r.abs().max()))


def test_the_shipped_property_checks_pass_the_layers_and_catch_broken_ones():
    from sphgnn.testing import assert_paths_agree, assert_relabelling_commutes

    for labelling in ("north", "canonical"):  # equal and unequal orientation classes
        g = sphere_graph(2, labelling)
        for cls in (MeshConv, OrientedMeshConv, SubdivNetConv):
            assert_paths_agree(cls(5, 3), g)
            assert_relabelling_commutes(cls(5, 3), g)

    class NodeOrder(MeshConv):  # reads the node numbering, not the graph
        def forward(self, x, *args, **kwargs):
            ramp = torch.arange(x.size(0), dtype=x.dtype).unsqueeze(1)
            return super().forward(x, *args, **kwargs) + ramp

    with pytest.raises(AssertionError, match="relabelled nodes"):
        assert_relabelling_commutes(NodeOrder(5, 3), sphere_graph(2))


@pytest.mark.parametrize(
    "method, labelling, path",
    [
        ("_batch_gather", "north", "nbr path: output"),  # equal classes: one batch gather
        ("_unequal_classes", "canonical", "nbr path: output"),
        ("_layout_rows", "north", "GroupedLayout path: output"),
    ],
)
def test_the_shipped_path_check_catches_each_broken_fast_path(method, labelling, path):
    from sphgnn.testing import assert_paths_agree

    def swapped(self, x, stencil):  # this path alone reads the slots in another order
        index = stencil.index.view(-1, 4)[:, [0, 2, 1, 3]].reshape(-1)
        return getattr(OrientedMeshConv, method)(self, x, stencil._replace(index=index))

    broken = type("Swapped", (OrientedMeshConv,), {method: swapped})
    with pytest.raises(AssertionError, match=path):
        assert_paths_agree(broken(5, 3), sphere_graph(2, labelling))


def test_blocks_reset_every_layer_they_hold():
    from sphgnn.nn import ConvBNReLU, MeshConvBlock

    g = sphere_graph(2)
    for block in (ConvBNReLU(4, 6, "oriented"), MeshConvBlock(4, 6, "oriented")):
        block.train()(torch.randn(g.num_nodes, 4), nbr=g.nbr, orientation=g.orientation)
        with torch.no_grad():
            for p in block.parameters():
                p.fill_(0.5)
        block.reset_parameters()
        for name, module in block.named_modules():
            if isinstance(module, torch.nn.BatchNorm1d):  # weights 1, bias 0, statistics reset
                assert torch.equal(module.weight, torch.ones_like(module.weight)), name
                assert torch.equal(module.running_mean, torch.zeros_like(module.running_mean))
                assert int(module.num_batches_tracked) == 0
            elif isinstance(module, torch.nn.Linear):  # the conv's weights drawn again
                assert not torch.equal(module.weight, torch.full_like(module.weight, 0.5)), name


@pytest.mark.slow
def test_the_readmes_nbr_call_compiles_and_exports_and_cached_layers_build_once(monkeypatch):
    import sphgnn.nn.conv.base as base

    torch._dynamo.reset()
    g = sphere_graph(3)
    x = torch.randn(g.num_nodes, 8)
    conv = MeshConv(8, 4)
    compiled = torch.compile(conv, fullgraph=True)  # fullgraph: a break raises
    torch.testing.assert_close(compiled(x, nbr=g.nbr), conv(x, nbr=g.nbr))
    exported = torch.export.export(conv, (x,), {"nbr": g.nbr}).module()
    torch.testing.assert_close(exported(x, nbr=g.nbr), conv(x, nbr=g.nbr))
    # an oriented layer reads its class counts once: cached, every later call reuses them
    oriented = OrientedMeshConv(8, 4, cached=True)
    first = oriented(x, nbr=g.nbr, orientation=g.orientation)
    builds = []
    real = base.build_stencil
    monkeypatch.setattr(base, "build_stencil", lambda *a, **k: builds.append(1) or real(*a, **k))
    compiled = torch.compile(oriented, fullgraph=True)
    torch.testing.assert_close(compiled(x, nbr=g.nbr, orientation=g.orientation), first)
    assert builds == []
    oriented.reset_parameters()  # drops the cache with the weights
    oriented(x, nbr=g.nbr, orientation=g.orientation)
    assert builds == [1]


@pytest.mark.parametrize("cls", [MeshConv, OrientedMeshConv, SubdivNetConv])
def test_in_channels_minus_one_sizes_the_layer_by_its_first_input(cls):
    g = sphere_graph(2)
    x = torch.randn(g.num_nodes, 5)
    lazy = cls(-1, 3)
    assert lazy.in_channels == -1
    out = lazy(x, nbr=g.nbr, orientation=g.orientation)
    assert lazy.in_channels == 5 and lazy.lin.weight.shape == (lazy.num_orientations * 3, 20)
    sized = cls(5, 3)
    sized.load_state_dict(lazy.state_dict())
    torch.testing.assert_close(sized(x, nbr=g.nbr, orientation=g.orientation), out)
    with pytest.raises(ValueError, match="must have 5 channels"):
        lazy(torch.randn(g.num_nodes, 4), nbr=g.nbr, orientation=g.orientation)
    with pytest.raises(ValueError, match="channels must be positive"):
        cls(-2, 3)
