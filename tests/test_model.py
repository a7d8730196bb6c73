"""SphereDepthUNet: the supplementary table's shapes, errors, buffers."""

import numpy as np
import pytest
import torch

from sphgnn import mesh
from sphgnn.graph import sphere_graph
from sphgnn.models import SphereDepthUNet

SMALL = 1 / 16  # 4 channels where the paper has 64


@pytest.mark.parametrize("mr, tr", [(5, 1), (5, 2), (6, 1), (6, 2)])
def test_output_shapes_and_positive_depths(mr, tr):
    torch.manual_seed(0)
    model = SphereDepthUNet(mr, tr, width=SMALL)
    x = torch.randn(2, 20 * 4**mr, 3 * 4**tr)
    out = model(x)
    assert [tuple(o.shape) for o in out] == [(2, 20 * 4 ** (mr - s), 4**tr) for s in range(4)]
    assert all((o > 0).all() for o in out)
    sum(o.mean() for o in out).backward()
    assert all(p.grad is not None for p in model.parameters())


def test_paper_width_layer_by_layer():
    model = SphereDepthUNet(5, 2)
    convb = [[b.conv1.conv.out_channels for b in stage] for stage in model.encoder]
    # the supplementary table's convb_s0 .. convb_s2 output channels, stage by stage
    table = [[64, 64], [64, 128], [128, 128, 256], [256, 256, 512], [512] * 3, [512] * 3]
    assert convb == table
    assert model.encoder[0][0].conv1.conv.in_channels == 3 * 16
    dconv = {int(s): (m.conv.in_channels, m.conv.out_channels) for s, m in model.decoder.items()}
    assert dconv == {4: (512, 512), 3: (1024, 256), 2: (512, 128), 1: (256, 64), 0: (128, 32)}
    assert {int(s): (h.in_channels, h.out_channels) for s, h in model.heads.items()} == {
        3: (256, 16),
        2: (128, 16),
        1: (64, 16),
        0: (32, 16),
    }


def test_fewer_pools_for_small_mr():
    model = SphereDepthUNet(3, 1, width=SMALL, num_pools=3)
    out = model(torch.randn(2, 1280, 12))
    assert model.output_stages == [0, 1, 2]
    assert [tuple(o.shape) for o in out] == [(2, 1280, 4), (2, 320, 4), (2, 80, 4)]


def test_batch_is_one_pass_and_matches_single_samples_in_eval():
    model = SphereDepthUNet(3, 1, width=SMALL, num_pools=3).eval()
    x = torch.randn(3, 1280, 12)
    with torch.no_grad():
        batched = model(x)
        single = [model(x[i : i + 1]) for i in range(3)]
    for s, o in enumerate(batched):
        torch.testing.assert_close(o, torch.cat([r[s] for r in single]), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kernel", ["mesh", "oriented"])
def test_topology_buffers_are_not_saved(kernel):
    model = SphereDepthUNet(3, 0, width=SMALL, num_pools=2, labelling="native", kernel=kernel)
    assert not any("layouts" in k for k in model.state_dict())
    assert {n.split(".")[1] for n, _ in model.named_buffers() if "layouts" in n} == {"1", "2", "3"}
    assert model.layout(3).stencil(2).index.numel() == 2 * 4 * mesh.num_faces(3)
    if kernel == "oriented":  # grouped by orientation class
        upright = int((mesh.orientation(3, "native") > 0).sum())
        assert model.layout(3).sizes == (upright, mesh.num_faces(3) - upright)
    else:
        assert model.layout(3).sizes == (mesh.num_faces(3),)
    assert not model.layout(1).with_parent and model.layout(2).with_parent


def node_order_forward(model, x):
    """The model's own modules composed in node order with the public layer API (``nbr`` and
    ``orientation``, reshape pooling): what the grouped layout must reproduce."""
    graphs = {lv: sphere_graph(lv, model.labelling) for lv in range(model.mr + 1)}

    def graph(level):
        return {"nbr": graphs[level].nbr, "orientation": graphs[level].orientation}

    skips, h = [], x
    for stage, blocks in enumerate(model.encoder):
        if stage:
            h = model.pool(h)
        for block in blocks:
            h = block(h, **graph(model.mr - stage))
        skips.append(h)
    outputs = []
    for stage in reversed(range(model.num_pools)):
        h = model.unpool[str(stage)](h)
        if stage < 4:
            h = torch.cat([h, skips[stage]], dim=-1)
        h = model.decoder[str(stage)](h, **graph(model.mr - stage))
        if str(stage) in model.heads:
            depth = model.heads[str(stage)](h, **graph(model.mr - stage))
            outputs.append(torch.nn.functional.softplus(depth) + model.depth_floor)
    return outputs[::-1]


@pytest.mark.parametrize(
    "kernel, labelling, unpool",
    [
        ("oriented", "north", "copy"),
        ("oriented", "native", "smooth"),
        ("mesh", "canonical", "copy"),
        ("subdivnet", "north", "smooth"),
    ],
)
def test_the_grouped_layout_computes_the_node_order_network(kernel, labelling, unpool):
    torch.manual_seed(0)
    model = SphereDepthUNet(
        3, 1, width=SMALL, num_pools=3, kernel=kernel, labelling=labelling, unpool=unpool
    ).double()
    x = torch.randn(3, 1280, 12, dtype=torch.float64)
    for train in (True, False):  # batch statistics over all rows, then the running ones
        model.train(train)
        ref, out = node_order_forward(model, x), model(x)
        assert len(out) == len(ref) == 3
        for a, b in zip(out, ref):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-10)
    model.train()
    w = [torch.randn_like(o) for o in ref]
    g_out = torch.autograd.grad(sum((o * v).sum() for o, v in zip(model(x), w)), model.parameters())
    g_ref = torch.autograd.grad(
        sum((o * v).sum() for o, v in zip(node_order_forward(model, x), w)), model.parameters()
    )
    for a, b in zip(g_out, g_ref):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-9)


@pytest.mark.parametrize("kernel, labelling", [("mesh", "canonical"), ("oriented", "north")])
def test_subdivnet_kernel_smooth_unpool_and_checkpointing_run(kernel, labelling):
    torch.manual_seed(0)
    x = torch.randn(2, 1280, 12)
    for kwargs in (
        {"kernel": "subdivnet"},
        {"activation_checkpointing": True, "kernel": kernel},
        {"unpool": "smooth"},
    ):
        model = SphereDepthUNet(3, 1, width=SMALL, num_pools=2, labelling=labelling, **kwargs)
        out = model(x)
        sum(o.mean() for o in out).backward()
    ref = SphereDepthUNet(3, 1, width=SMALL, num_pools=2, kernel=kernel, labelling=labelling)
    ckpt = SphereDepthUNet(
        3,
        1,
        width=SMALL,
        num_pools=2,
        activation_checkpointing=True,
        kernel=kernel,
        labelling=labelling,
    )
    ckpt.load_state_dict(ref.state_dict())
    g_ref = torch.autograd.grad(sum(o.sum() for o in ref(x)), list(ref.parameters()))
    g_ckpt = torch.autograd.grad(sum(o.sum() for o in ckpt(x)), list(ckpt.parameters()))
    for a, b in zip(g_ref, g_ckpt):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    # the recomputation does not update BatchNorm's running statistics a second time
    for (name, a), b in zip(ref.state_dict().items(), ckpt.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=name)


def test_blocks_run_on_any_slot_graph_and_agree_with_the_fast_path():
    from sphgnn.graph import sphere_graph
    from sphgnn.nn import ConvBNReLU, MeshConvBlock

    g = sphere_graph(2, "north")
    x = torch.randn(g.num_nodes, 6)
    for kernel in ("mesh", "oriented"):
        for block in (MeshConvBlock(6, 8, kernel), ConvBNReLU(6, 8, kernel)):
            out = block(x, g.edge_index, g.edge_type, orientation=g.orientation)
            assert out.shape == (g.num_nodes, 8) and (out >= 0).all()
            torch.testing.assert_close(
                block(x, nbr=g.nbr, orientation=g.orientation), out, rtol=1e-5, atol=1e-6
            )


def test_the_oriented_model_gives_each_class_its_own_weights():
    model = SphereDepthUNet(3, 1, width=SMALL, num_pools=2, kernel="oriented", labelling="north")
    shared = SphereDepthUNet(3, 1, width=SMALL, num_pools=2, kernel="mesh", labelling="north")
    convs = [m for m in model.modules() if type(m).__name__ == "OrientedMeshConv"]
    assert len(convs) == len(
        [m for m in shared.modules() if type(m).__name__ == "MeshConv"]
    )  # heads too
    assert all(m.lin.out_features == 2 * m.out_channels for m in convs)
    assert sum(p.numel() for p in model.parameters()) > 1.8 * sum(
        p.numel() for p in shared.parameters()
    )
    assert model.layout(3).sizes == tuple(np.bincount(mesh.orientation(3, "north") < 0))


def test_clear_errors():
    with pytest.raises(ValueError, match="num_pools=5 exceeds mr=3.*num_pools=3"):
        SphereDepthUNet(3, 1)
    model = SphereDepthUNet(3, 1, width=SMALL, num_pools=2)
    with pytest.raises(
        ValueError,
        match=r"x must have shape \[B, 20\*4\^mr, in_channels\*4\^tr\] = \[B, 1280, 12\]",
    ):
        model(torch.randn(2, 1280, 3))
    with pytest.raises(ValueError, match="got \\[1280, 12\\]"):
        model(torch.randn(1280, 12))
    with pytest.raises(ValueError, match="kernel must be one of"):
        SphereDepthUNet(3, 1, num_pools=2, kernel="gcn")
    with pytest.raises(ValueError, match="tr must be an integer in 0..2"):
        SphereDepthUNet(7, 3)


def test_the_forward_pass_traces_as_one_graph_in_training_and_in_eval():
    """No host sync (``.item()``, boolean indexing) and no data-dependent branch in the forward
    pass, the activation-checkpointing recomputation flag included."""
    import torch._dynamo as dynamo

    model = SphereDepthUNet(3, 1, width=SMALL, num_pools=2, kernel="oriented", labelling="north")
    x = torch.randn(2, 1280, 12)
    for train in (True, False):
        model.train(train)
        dynamo.reset()
        assert dynamo.explain(model)(x).graph_break_count == 0


@pytest.mark.parametrize(
    "name, extra",
    [("spheredepth", []), ("equirect_unet", []), ("fusion", []), ("fusion", ["model.head=sphere"])],
)
@pytest.mark.parametrize("num_pools", [1, 2, 3])
def test_the_runtime_knows_each_models_output_stages_without_building_it(
    tiny_config, tmp_path, name, extra, num_pools
):
    from sphgnn.runtime import build_domain, build_model, build_to_sphere

    cfg = tiny_config(tmp_path, f"model.name={name}", f"model.num_pools={num_pools}", *extra)
    stages = build_model(cfg).output_stages
    assert stages == list(range(num_pools))  # every stage of up to HEAD_STAGES pools has a head
    assert list(build_to_sphere(cfg).stages) == stages
    domain = build_domain(cfg)
    if hasattr(domain, "stages"):
        assert domain.stages == stages
