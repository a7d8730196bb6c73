"""The fast paths' topology: a node's stencil ``(i, n1(i), n2(i), n3(i))`` of ordered neighbour
slots, precomputed once as a gather index, in node order (:class:`Stencil`, :func:`build_stencil`)
or over a :class:`~sphgnn.nn.GroupedLayout`'s rows (:class:`LayoutStencil`); the check of the
slots of a general graph (:func:`validate_slots`) is :mod:`sphgnn.graph`'s, re-exported."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from ..graph import NUM_SLOTS, validate_slots  # the slots' contract, re-exported here
from .tracing import is_traced


def stencil_index(nbr: Tensor) -> Tensor:
    """``[N, 3]`` neighbour table -> flat gather index ``[4N]`` of ``(i, n1(i), n2(i), n3(i))``."""
    if nbr.dim() != 2 or nbr.size(1) != NUM_SLOTS or nbr.dtype.is_floating_point:
        raise ValueError(
            f"nbr must be an integer tensor of shape [N, 3], got {nbr.dtype} {list(nbr.shape)}"
        )
    own = torch.arange(nbr.size(0), device=nbr.device, dtype=nbr.dtype).unsqueeze(1)
    return torch.cat([own, nbr], dim=1).reshape(-1)


class Stencil(NamedTuple):
    """A node-order stencil (:func:`build_stencil`): built once, reused every call.

    The layer reads ``x`` ``[..., N, C]`` (every leading dim shares the stencil) and returns
    ``[..., N, C_out]`` in node order.

    Attributes:
        index: int64 ``[4N]``, the gather index of ``(i, n1(i), n2(i), n3(i))`` into the node dim,
            the nodes grouped by orientation class (class 0 first) when ``restore`` is set.
        sizes: nodes per class, in that order (one entry when the nodes are not grouped).
        restore: int64 ``[N]``, the row of node ``i`` among the grouped rows (``None``: not
            grouped).
    """

    index: Tensor
    sizes: tuple[int, ...]
    restore: Tensor | None = None


class LayoutStencil(NamedTuple):
    """The stencil of the rows of a :class:`sphgnn.nn.GroupedLayout` (``GroupedLayout.stencil``).

    The layer reads the layout's rows ``[M, C]`` (the whole batch, grouped by class) and returns
    ``[R, C_out]`` in the index's row order, so that features stay grouped from layer to layer.

    Attributes:
        index: int64 ``[4R]``, the gather index of each output row's stencil into the ``M`` rows.
        sizes: nodes per class of one sample: the rows of class ``c`` are one block of
            ``B * sizes[c]``.
        inverse: when the source rows are each read equally often (a closed mesh: 4 times), the
            positions that read each row (:func:`~sphgnn.nn.functional.gather_inverse`): the
            backward pass is then a gather too; ``None`` otherwise.
    """

    index: Tensor
    sizes: tuple[int, ...]
    inverse: Tensor | None = None


def build_stencil(
    nbr: Tensor, orientation: Tensor | None = None, num_orientations: int = 2
) -> Stencil:
    """The :class:`Stencil` of a full neighbour table ``nbr`` [N, 3].

    With ``orientation`` (int [N], class 0 .. ``num_orientations - 1`` of each node, e.g.
    ``SphereGraph.orientation``) the rows are grouped by class, so that an orientation-aware layer
    runs one matrix product per class. Reads the class counts once (a host sync on a GPU, a graph
    break under ``torch.compile``): build it once per graph, not per call. Without
    ``orientation`` it reads no values when traced, so ``conv(x, nbr=nbr)`` of a one-weight-set
    layer compiles without a break.
    """
    index = stencil_index(nbr)
    traced = is_traced()
    # the range check reads values: eager only (traced, an index out of range still fails)
    if not traced and nbr.numel() and (int(nbr.min()) < 0 or int(nbr.max()) >= nbr.size(0)):
        raise ValueError(
            f"nbr must hold node indices 0..{nbr.size(0) - 1} in every slot (a full neighbour "
            f"table), got {int(nbr.min())}..{int(nbr.max())}: use edge_index / edge_type for "
            "graphs with empty slots"
        )
    if orientation is None:
        return Stencil(index, (nbr.size(0),))
    if orientation.shape != (nbr.size(0),) or orientation.dtype.is_floating_point:
        raise ValueError(
            f"orientation must be an integer tensor of shape [N] = [{nbr.size(0)}], "
            f"got {orientation.dtype} {list(orientation.shape)}"
        )
    counts = torch.bincount(orientation, minlength=num_orientations)
    if counts.numel() != num_orientations or int(orientation.min()) < 0:
        raise ValueError(f"orientation must hold classes 0..{num_orientations - 1}")
    order = torch.argsort(orientation, stable=True)
    restore = torch.empty_like(order)
    restore[order] = torch.arange(order.numel(), device=order.device)
    grouped = index.view(-1, 4).index_select(0, order).reshape(-1)
    return Stencil(grouped, tuple(int(c) for c in counts), restore)


__all__ = [
    "NUM_SLOTS",
    "LayoutStencil",
    "Stencil",
    "build_stencil",
    "stencil_index",
    "validate_slots",
]
