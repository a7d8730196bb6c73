"""The convolutions, pooling and the whole SphereDepthUNet, layer by layer."""

from __future__ import annotations

import statistics

import torch
from torch_geometric.data import Batch
from torch_scatter import scatter, scatter_max, scatter_mean

from sphgnn import backend, graph, mesh
from sphgnn.nn import (
    GroupedLayout,
    MeshConv,
    MeshPool,
    NodeBatchNorm,
    OrientedMeshConv,
    build_stencil,
    stencil_index,
)
from sphgnn.nn.pool import first_max
from studies.profiling import (
    median_time,
    sgemm_gflops,
)

from .common import ms


def composed(fn):
    """``fn`` with the mesh convolutions' stencils gathered, then multiplied (the reference of
    the fused kernel, ``sphgnn.backend.stencil_linear``)."""

    def run():
        with backend.switches(stencil_linear="composed"):
            return fn()

    return run


def section_layers(repeat: int) -> list[str]:
    """Markdown lines of the layers section: convolutions, pooling and the whole SphereDepthUNet."""
    torch.manual_seed(0)
    batch, channels = 4, 64
    peak = sgemm_gflops()
    lines = [
        "## Layers",
        "",
        f"Batch {batch}, {channels} -> {channels} channels, float32, {torch.get_num_threads()} "
        f"threads; median of {repeat} calls. Reference: gather the 3 neighbours, concatenate with "
        "the node, one Linear. Conv2d:",
        "a 2x2 kernel (the same 4 taps) on an image with as many pixels as the level has faces. "
        "The",
        "machine's measured fp32 matrix-multiply throughput (2048^3 torch.mm): "
        f"**{peak:.0f} GFLOP/s**.",
        "",
        "| level | faces | layer | forward (ms) | forward+backward (ms) | vs reference (f+b) |",
        "|---:|---:|---|---:|---:|---:|",
    ]
    for level in (5, 6):
        g = graph.sphere_graph(level)
        num = g.num_nodes
        conv = MeshConv(channels, channels)
        lin = torch.nn.Linear(4 * channels, channels)
        x = torch.randn(batch, num, channels, requires_grad=True)
        gi = stencil_index(g.nbr)
        oriented = OrientedMeshConv(channels, channels)
        grouped = build_stencil(g.nbr, g.orientation)
        layout = GroupedLayout(g.nbr, g.orientation)
        layout_stencil = layout.stencil(batch)
        rows = layout.pack(x.detach()).requires_grad_()
        big = Batch.from_data_list([g] * batch)
        x_flat = x.detach().reshape(-1, channels).requires_grad_()
        nbr = g.nbr
        side = {5: (128, 160), 6: (256, 320)}[level]
        conv2d = torch.nn.Conv2d(
            channels, channels, 2
        )  # input padded by one: output has `num` pixels
        img = torch.randn(batch, channels, side[0] + 1, side[1] + 1, requires_grad=True)
        assert side[0] * side[1] == num
        variants = {
            "reference": (
                lambda: lin(torch.cat([x] + [x.index_select(1, nbr[:, k]) for k in range(3)], -1)),
                x,
            ),
            "MeshConv fast (nbr)": (lambda: conv(x, stencil=gi), x),
            "OrientedMeshConv fast (grouped stencil)": (lambda: oriented(x, stencil=grouped), x),
            "OrientedMeshConv on a GroupedLayout (fused stencils)": (
                lambda: oriented(rows, stencil=layout_stencil),
                rows,
            ),
            "OrientedMeshConv on a GroupedLayout (composed: gather, then product)": (
                composed(lambda: oriented(rows, stencil=layout_stencil)),
                rows,
            ),
            "MeshConv generic (edge_index)": (
                lambda: conv(x_flat, big.edge_index, big.edge_type),
                x_flat,
            ),
            "Conv2d 2x2": (lambda: conv2d(img), img),
        }
        results = {}
        for name, (fn, _) in variants.items():
            with torch.no_grad():
                t_fwd = median_time(fn, repeat)
            t_fb = median_time(lambda: fn().sum().backward(), repeat)
            results[name] = (t_fwd, t_fb)
        ref = results["reference"][1]
        for name, (t_fwd, t_fb) in results.items():
            lines.append(
                f"| {level} | {num:,} | {name} | {ms(t_fwd)} | {ms(t_fb)} | {t_fb / ref:.2f}x |"
            )

    lines += [
        "",
        "Pooling (max over the 4 children), batch 4, 64 channels, forward+backward:",
        "",
        "| level | reshape, C++ kernel (ms) | reshape, `torch.max` (ms) "
        "| with a cluster vector (ms) |",
        "|---:|---:|---:|---:|",
    ]
    pool = MeshPool("max")
    for level in (5, 6):
        num = mesh.num_faces(level)
        x = torch.randn(batch * num, channels, requires_grad=True)
        cluster = torch.arange(batch * num) // 4
        t_reshape = median_time(lambda: pool(x).sum().backward(), repeat)
        with backend.switches(kernels="torch"):
            t_torch = median_time(lambda: pool(x).sum().backward(), repeat)
        t_scatter = median_time(lambda: pool(x, cluster, batch * num // 4).sum().backward(), repeat)
        lines.append(f"| {level} | {ms(t_reshape)} | {ms(t_torch)} | {ms(t_scatter)} |")

    lines.append("")
    return lines + _scatter_against_torch(repeat, batch, channels) + _batch_norm(repeat)


def _scatter_against_torch(repeat: int, batch: int, channels: int) -> list[str]:
    """torch_scatter's reductions where sphgnn uses them, against torch's own operations
    computing the same numbers (the same tie rule for max: :func:`sphgnn.nn.pool.first_max`)."""

    def mean(x, index, size):
        total = x.new_zeros(size, x.size(1)).index_add_(0, index, x)
        count = torch.bincount(index, minlength=size).clamp_min(1).to(x.dtype)
        return total / count[:, None]

    lines = [
        f"torch_scatter against torch's own operations for the same numbers, batch {batch}, "
        f"{channels} channels, forward+backward, median of {repeat}: the generic convolution's "
        "sum of messages into slots (`index_add_`), and MeshPool with a cluster vector (max: "
        "`first_max`, torch's `scatter_reduce` keeping scatter_max's tie rule; mean: `index_add_` "
        "over the counts).",
        "",
        "| level | operation | torch_scatter (ms) | torch (ms) | torch / torch_scatter |",
        "|---:|---|---:|---:|---:|",
    ]
    for level in (5, 6):
        g = graph.sphere_graph(level)
        rows = batch * g.num_nodes
        messages = torch.randn(3 * rows, channels, requires_grad=True)  # one per edge
        slot = g.edge_index[1] * 3 + g.edge_type  # each edge fills one slot of the buffer
        slots = torch.cat([slot + 3 * g.num_nodes * b for b in range(batch)])
        x = torch.randn(rows, channels, requires_grad=True)
        cluster = torch.arange(rows) // 4
        size = rows // 4
        cases = {
            "sum into slots (generic conv)": (
                lambda: scatter(messages, slots, dim=0, dim_size=3 * rows, reduce="sum"),
                lambda: messages.new_zeros(3 * rows, channels).index_add_(0, slots, messages),
            ),
            "max over a cluster (MeshPool)": (
                lambda: scatter_max(x, cluster, dim=0, dim_size=size)[0],
                lambda: first_max(x, cluster, size),
            ),
            "mean over a cluster (MeshPool)": (
                lambda: scatter_mean(x, cluster, dim=0, dim_size=size),
                lambda: mean(x, cluster, size),
            ),
        }
        for name, (theirs, ours) in cases.items():
            torch.testing.assert_close(ours(), theirs())  # the same numbers
            t_theirs = median_time(lambda fn=theirs: fn().sum().backward(), repeat)
            t_ours = median_time(lambda fn=ours: fn().sum().backward(), repeat)
            lines.append(
                f"| {level} | {name} | {ms(t_theirs)} | {ms(t_ours)} | {t_ours / t_theirs:.2f} |"
            )
    lines.append("")
    return lines


def _batch_norm(repeat: int) -> list[str]:
    """NodeBatchNorm and ReLU in training mode, forward+backward: the native path against the
    fused one (``sphgnn.backend.batch_norm``), alternating round by round at the study's row
    counts and widths."""
    lines = [
        "NodeBatchNorm then ReLU (and with the block's residual added before it), training "
        f"mode, forward+backward, at the rows and widths of the study's models: "
        "`torch.nn.BatchNorm1d`, the add and `relu` (`sphgnn.backend.batch_norm = 'native'`) "
        "against `batch_norm_act` (`'fused'`: one autograd node), its sums in PyTorch "
        "operations over rows folded to a few hundred values (`sphgnn.backend.kernels = "
        "'torch'`) and in the C++ kernels (`'auto'`, the default); alternating, "
        f"{repeat} rounds of 3 calls, the median. 'auto' takes the fused path on the CPU below "
        f"{backend.kernel_batch_norm_max_channels} channels with the kernels "
        f"({backend.batch_norm_max_channels} without).",
        "",
        "| rows | channels | residual | native (ms) | fused, PyTorch (ms) | fused, C++ (ms) "
        "| PyTorch / native | C++ / native |",
        "|---:|---:|---|---:|---:|---:|---:|---:|",
    ]
    shapes = [(81920, 19, False), (20480, 19, False), (20480, 19, True), (20480, 38, False)]
    shapes += [(5120, 38, False), (5120, 77, False), (1280, 154, False), (1280, 231, False)]
    shapes += [(20480, 64, False), (1280, 512, False)]
    paths = {
        "native": {"batch_norm": "native"},
        "torch": {"batch_norm": "fused", "kernels": "torch"},
        "cpp": {"batch_norm": "fused", "kernels": "auto"},
    }
    for rows, channels, residual in shapes:
        bn = NodeBatchNorm(channels)
        x = torch.randn(rows, channels, requires_grad=True)
        r = torch.randn(rows, channels, requires_grad=True) if residual else None
        grad = torch.randn(rows, channels)
        times: dict[str, list[float]] = {path: [] for path in paths}
        for _ in range(repeat):
            for path, switches in paths.items():
                with backend.switches(**switches):
                    times[path].append(median_time(lambda: bn(x, r, relu=True).backward(grad), 3))
        native, torch_ops, cpp = (statistics.median(times[m]) for m in paths)
        lines.append(
            f"| {rows:,} | {channels} | {'yes' if residual else 'no'} | {ms(native)} "
            f"| {ms(torch_ops)} | {ms(cpp)} | {torch_ops / native:.2f} | {cpp / native:.2f} |"
        )
    lines.append("")
    return lines
