"""Pooling and unpooling along the subdivision hierarchy.

On the icosphere the children of face ``i`` are faces ``4i .. 4i+3``, also in a PyG batch of
spheres (node-major) and in a dense ``[B, F, C]`` tensor: pooling is then a reshape and unpooling
a ``repeat_interleave``. For any other graph pass the cluster assignment (``cluster[i]`` is the
parent of node ``i``); pooling then scatters: the maximum in torch's own operations
(:func:`first_max`, 0.7x ``torch_scatter.scatter_max``'s time forward+backward on the 2-core CPU
of docs/benchmarks.md), the mean with torch_scatter (as fast as torch's ``index_add_`` there).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor
from torch_scatter import scatter_mean

from ..mesh import smooth_unpool_stencil
from .functional import max_of_children

CHILDREN = 4


def first_max(x: Tensor, cluster: Tensor, num_clusters: int) -> Tensor:
    """``torch_scatter.scatter_max(x, cluster, dim=0)[0]`` in torch's own operations (two
    ``scatter_reduce`` and a gather; faster on the CPU measured, and traced by ``torch.compile``
    without a break): each ``(cluster, channel)`` takes its first maximal row, so the whole
    gradient goes to one row, as ``scatter_max``'s does on the CPU; a cluster with no row reads 0.
    A NaN propagates, as in the reshape path and ``torch.max`` (``scatter_max`` skips it).

    Shapes: ``x`` [N, C], ``cluster`` [N] -> [num_clusters, C].
    """
    rows = x.size(0)
    index = cluster.unsqueeze(1).expand_as(x)
    with torch.no_grad():
        best = x.new_full((num_clusters, x.size(1)), float("-inf"))
        best = best.scatter_reduce(0, index, x, "amax", include_self=True)
        order = torch.arange(rows, device=x.device).unsqueeze(1).expand_as(x)
        candidate = torch.where(x == best.gather(0, index), order, rows)
        first = torch.full_like(best, rows, dtype=torch.long)
        first = first.scatter_reduce(0, index, candidate, "amin", include_self=True)
    picked = x.gather(0, first.clamp_max(rows - 1))
    missing = torch.where(torch.isnan(best), best, torch.zeros_like(best))  # NaN, or no row
    return torch.where(first < rows, picked, missing)


class MeshPool(torch.nn.Module):
    r"""Merge each face's children:
    :math:`\mathbf{x}'_p = \mathrm{reduce}_{i : c(i) = p}\, \mathbf{x}_i`.

    Without ``cluster`` the children of parent ``p`` are nodes ``4p .. 4p+3`` (the layout of every
    :class:`~sphgnn.graph.MeshHierarchy` level, and of PyG batches of them): a reshape. With
    ``cluster`` (``MeshHierarchy.cluster(level)``, or any assignment) it scatters.

    Args:
        reduce: ``"max"`` (the paper) or ``"mean"``. With ``"max"``, tied children (for example all
            zero after a ReLU) pass the whole gradient to one of them, as
            ``torch_scatter.scatter_max`` does
            (``torch.Tensor.scatter_reduce("amax", include_self=False)`` would lose part of it).

    Shapes:
        - **input:** ``x`` :math:`(*, N, C)`; optional ``cluster`` :math:`(N)` with ``x``
          :math:`(N, C)` and ``num_clusters`` (default ``cluster.max() + 1``, a host sync; pass
          it under ``torch.compile``, which then traces the pooling break-free).
        - **output:** :math:`(*, N / 4, C)`, or ``(num_clusters, C)`` with ``cluster``.
    """

    def __init__(self, reduce: Literal["max", "mean"] = "max"):
        super().__init__()
        if reduce not in ("max", "mean"):
            raise ValueError(f"reduce must be 'max' or 'mean', got {reduce!r}")
        self.reduce = reduce

    def forward(
        self, x: Tensor, cluster: Tensor | None = None, num_clusters: int | None = None
    ) -> Tensor:
        """Reduce the children of each parent (shapes as in the class docstring)."""
        if cluster is None:
            if x.dim() < 2 or x.size(-2) % CHILDREN:
                raise ValueError(
                    f"x must be [..., N, C] with N divisible by 4, got {list(x.shape)}"
                )
            if self.reduce == "max":
                return max_of_children(x, CHILDREN)
            return x.unflatten(-2, (x.size(-2) // CHILDREN, CHILDREN)).mean(dim=-2)
        if x.dim() != 2 or cluster.shape != x.shape[:1]:
            raise ValueError(
                f"with cluster, x must be [N, C] and cluster [N]; got {list(x.shape)} "
                f"and {list(cluster.shape)}"
            )
        if self.reduce == "max":
            size = int(cluster.max()) + 1 if num_clusters is None else num_clusters
            return first_max(x, cluster, size)
        return scatter_mean(x, cluster, dim=0, dim_size=num_clusters)

    def extra_repr(self) -> str:
        """Describe the reduction in the module's repr."""
        return f"reduce={self.reduce!r}"


UNPOOL_MODES = ("copy", "smooth")
""":class:`MeshUnpool`'s modes: each child a copy of its parent, or interpolated from the parent's
neighbours."""


class MeshUnpool(torch.nn.Module):
    r"""Split each face into its 4 children.

    ``mode="copy"`` (the paper): :math:`\mathbf{x}'_i = \mathbf{x}_{c(i)}`. ``mode="smooth"``: each
    child interpolates linearly between its parent and the parent's three neighbours
    (:func:`sphgnn.mesh.smooth_unpool_stencil`, precomputed for the parent ``level`` and held as
    non-persistent buffers); constants stay constant, linear signals stay nearly linear.

    Args:
        mode: ``"copy"`` or ``"smooth"`` (icosphere only; weights held in float64 and cast to the
            input's dtype, so float64 is exact: a constant stays constant to rounding).
        level: icosphere level of the input (required for ``"smooth"``).

    Shapes:
        - **input:** ``x`` :math:`(*, N, C)`; with ``"copy"`` an optional ``cluster`` :math:`(4N)`
          (parent of each child) for graphs other than the icosphere.
        - **output:** :math:`(*, 4N, C)`.
    """

    def __init__(self, mode: str = "copy", level: int | None = None):
        super().__init__()
        if mode not in UNPOOL_MODES:
            raise ValueError(f"mode must be 'copy' or 'smooth', got {mode!r}")
        self.mode, self.level = mode, level
        if mode == "smooth":
            if level is None:
                raise ValueError("MeshUnpool(mode='smooth') needs the icosphere level of its input")
            index, weight = smooth_unpool_stencil(level)
            self.register_buffer("index", torch.from_numpy(index).reshape(-1), persistent=False)
            # float64, cast to the input's dtype at use: exact in float64, a constant stays constant
            self.register_buffer("weight", torch.from_numpy(weight), persistent=False)

    def forward(self, x: Tensor, cluster: Tensor | None = None) -> Tensor:
        """Split each face into its children: ``x`` ``[*, N, C]`` to ``[*, 4N, C]``."""
        if self.mode == "copy":
            if cluster is None:
                return x.repeat_interleave(CHILDREN, dim=-2)
            return x.index_select(-2, cluster)
        children = self.weight.size(0)
        if x.size(-2) != children // CHILDREN:
            raise ValueError(
                f"MeshUnpool(level={self.level}) expects {children // CHILDREN} faces in dim -2, "
                f"got shape {list(x.shape)}"
            )
        stencil = x.index_select(-2, self.index).unflatten(-2, (children, 4))
        return (stencil * self.weight.to(x.dtype).unsqueeze(-1)).sum(-2)

    def extra_repr(self) -> str:
        """Describe the mode (and level) in the module's repr."""
        return f"mode={self.mode!r}" + (f", level={self.level}" if self.level is not None else "")


__all__ = ["MeshPool", "MeshUnpool", "first_max"]
