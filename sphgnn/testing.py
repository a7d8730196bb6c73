"""Property checks for ordered-neighbour layers, shipped for users who write their own.

e3nn's ``util/test.py`` is the model: the checks the package's own tests use, callable on any
:class:`~sphgnn.nn.OrderedNeighbourConv` subclass and any graph with slots.

* :func:`reference_conv` evaluates a layer node by node from its definition: the specification
  every execution path is tested against.
* :func:`assert_paths_agree`: the generic message passing, the fast gather of a full neighbour
  table, a precomputed :class:`~sphgnn.nn.Stencil`, a :class:`~sphgnn.nn.GroupedLayout` and, for
  concatenating layers, the fused stencil product give the reference's outputs and gradients.
* :func:`assert_relabelling_commutes`: renumbering the nodes renumbers the output (the layer
  reads the graph, not the node order).

Example::

    from sphgnn.graph import sphere_graph
    from sphgnn.testing import assert_paths_agree

    assert_paths_agree(MyConv(8, 4), sphere_graph(2, "north"))
"""

from __future__ import annotations

import copy

import torch
from torch import Tensor

from . import backend
from .nn import GroupedLayout, MeshConv, OrderedNeighbourConv, build_stencil, kernels
from .nn.stencil import NUM_SLOTS


def reference_conv(
    conv: OrderedNeighbourConv,
    x: Tensor,
    edge_index: Tensor,
    edge_type: Tensor,
    orientation: Tensor | None = None,
) -> Tensor:
    r"""``conv`` node by node, in loops: ``[N, C_in] -> [N, C_out]``.

    For :class:`~sphgnn.nn.MeshConv` and :class:`~sphgnn.nn.OrientedMeshConv` it is the paper's
    Eq. (2) from the slot weights :math:`\mathbf{W}^{o}_k` (``conv.weight``), independent of the
    layer's code; for other layers the stencil ``[x_i, x_{n_1(i)}, x_{n_2(i)}, x_{n_3(i)}]`` of
    each node (zeros for an empty slot) through the layer's own ``combine`` and the weights of
    the node's class. Slow (a Python loop per node): for graphs of up to a few thousand nodes.
    """
    classes = conv.num_orientations
    if classes > 1 and orientation is None:
        raise ValueError(
            f"{type(conv).__name__} has {classes} orientation classes: pass orientation"
        )
    incoming: dict[int, list[tuple[int, int]]] = {}  # node -> (slot, source) of its edges
    for source, target, slot in zip(*edge_index.tolist(), edge_type.tolist()):
        incoming.setdefault(target, []).append((slot, source))
    out = torch.zeros(x.size(0), conv.out_channels, dtype=x.dtype)
    for i in range(x.size(0)):
        o = 0 if orientation is None else int(orientation[i])
        stencil = [x[i]] + [torch.zeros_like(x[i]) for _ in range(NUM_SLOTS)]
        for slot, source in incoming.get(i, []):
            stencil[1 + slot] = x[source]
        if isinstance(conv, MeshConv):
            weight, bias = conv.weight[o], conv.bias
            value = sum(weight[k] @ stencil[k] for k in range(1 + NUM_SLOTS))
            out[i] = value if bias is None else value + bias[o]
        else:
            h = conv.combine(torch.stack(stencil).unsqueeze(0))[0]
            rows = slice(o * conv.out_channels, (o + 1) * conv.out_channels)
            value = conv.lin.weight[rows] @ h
            out[i] = value if conv.lin.bias is None else value + conv.lin.bias[rows]
    return out


def _outputs_and_gradients(conv, x, run) -> tuple[Tensor, list[Tensor]]:
    x = x.detach().requires_grad_()
    out = run(x)
    grads = torch.autograd.grad(out.square().sum(), [x, *conv.parameters()])
    return out.detach(), list(grads)


def assert_paths_agree(
    conv: OrderedNeighbourConv, graph, x: Tensor | None = None, batch: int = 2, tol: float = 1e-9
) -> None:
    """Assert that every execution path of ``conv`` on ``graph`` (a
    :class:`~sphgnn.graph.SphereGraph` or :class:`~sphgnn.graph.MeshDualGraph`: ``edge_index``,
    ``edge_type``, ``nbr``, ``orientation``) gives :func:`reference_conv`'s output, and that the
    fast paths' gradients (of the input and every parameter) equal the generic path's.

    Runs in float64 on a copy of ``conv`` with seeded random parameters; ``x`` defaults to a
    seeded random ``[N, C_in]``.
    Paths: generic (``edge_index``, ``edge_type``), ``nbr``, a :func:`build_stencil` stencil on
    ``batch`` stacked copies, a :class:`~sphgnn.nn.GroupedLayout` (packed, then unpacked), and,
    where it runs, the layout through the fused stencil product in float32 (to its rounding).
    """
    conv = copy.deepcopy(conv).double()  # the caller's layer, with whatever it was built with
    gen = torch.Generator().manual_seed(0)  # the caller's random state is left alone
    with torch.no_grad():
        for p in conv.parameters():
            p.copy_(torch.randn(p.shape, generator=gen, dtype=p.dtype))
    n = graph.nbr.size(0)
    if x is None:
        x = torch.randn(n, conv.in_channels, generator=gen)
    x = x.double()
    oriented = conv.num_orientations > 1
    orientation = graph.orientation if oriented else None
    reference = reference_conv(conv, x, graph.edge_index, graph.edge_type, orientation)
    generic = _outputs_and_gradients(
        conv, x, lambda t: conv(t, graph.edge_index, graph.edge_type, orientation=orientation)
    )
    stencil = build_stencil(graph.nbr, orientation) if oriented else build_stencil(graph.nbr)
    layout = GroupedLayout(graph.nbr, orientation)

    def grouped(t):  # the mean of `batch` identical samples: the gradients of one sample
        rows = layout.pack(t.expand(batch, -1, -1))
        return layout.unpack(conv(rows, stencil=layout.stencil(batch)), batch).mean(0)

    paths = {
        "nbr": lambda t: conv(t, nbr=graph.nbr, orientation=orientation),
        "stencil": lambda t: conv(t.expand(batch, -1, -1), stencil=stencil).mean(0),
        "GroupedLayout": grouped,
    }
    torch.testing.assert_close(generic[0], reference, rtol=0, atol=tol, msg="generic path")
    for name, run in paths.items():
        out, grads = _outputs_and_gradients(conv, x, run)
        torch.testing.assert_close(out, reference, rtol=0, atol=tol, msg=f"{name} path: output")
        for a, b in zip(grads, generic[1]):
            torch.testing.assert_close(a, b, rtol=0, atol=tol, msg=f"{name} path: gradient")
    _assert_fused_agrees(conv, layout, x, batch, reference, generic[1])


def _assert_fused_agrees(conv, layout, x, batch, reference, gradients) -> None:
    """Where sphgnn's fused stencil product runs (:func:`~sphgnn.nn.functional.stencil_linear`:
    float32, a concatenating ``combine``, a CPU with AVX-512F): the layout path through it
    against the float64 reference, to float32 rounding (1e-5 of each tensor's largest value)."""
    fast = copy.deepcopy(conv).float()
    stencil = layout.stencil(batch)
    if not fast._fusable(stencil) or kernels.stencil_linear_ops(fast.lin.weight) is None:
        return

    def grouped(t):
        rows = layout.pack(t.expand(batch, -1, -1))
        return layout.unpack(fast(rows, stencil=stencil), batch).mean(0)

    with backend.switches(stencil_linear="fused"):
        out, grads = _outputs_and_gradients(fast, x.float(), grouped)
    pairs = [("output", out, reference)] + [("gradient", a, b) for a, b in zip(grads, gradients)]
    for name, got, want in pairs:
        want = want.detach()  # the reference output carries the parameters' graph
        scale = float(want.abs().max()) or 1.0
        torch.testing.assert_close(
            got.double() / scale,
            want / scale,
            rtol=0,
            atol=1e-5,
            msg=f"fused GroupedLayout path (float32): {name}",
        )


def assert_relabelling_commutes(
    conv: OrderedNeighbourConv, graph, seed: int = 0, tol: float = 1e-10
) -> None:
    """Assert that renumbering the nodes of ``graph`` (node ``i`` becomes ``p[i]``, edges and
    orientation moved with them) renumbers ``conv``'s output the same way."""
    conv = copy.deepcopy(conv).double()  # the caller's layer is left in its dtype
    g = torch.Generator().manual_seed(seed)
    n = graph.nbr.size(0)
    p = torch.randperm(n, generator=g)
    x = torch.randn(n, conv.in_channels, dtype=torch.float64, generator=g)
    orientation = graph.orientation if conv.num_orientations > 1 else None
    moved_x = torch.empty_like(x)
    moved_x[p] = x
    moved_orientation = None
    if orientation is not None:
        moved_orientation = torch.empty_like(orientation)
        moved_orientation[p] = orientation
    with torch.no_grad():
        out = conv(x, graph.edge_index, graph.edge_type, orientation=orientation)
        moved = conv(moved_x, p[graph.edge_index], graph.edge_type, orientation=moved_orientation)
    torch.testing.assert_close(moved[p], out, rtol=0, atol=tol, msg="relabelled nodes")


__all__ = ["assert_paths_agree", "assert_relabelling_commutes", "reference_conv"]
