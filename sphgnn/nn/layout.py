"""Features of a batch of spheres kept grouped by orientation class from layer to layer.

An orientation-aware convolution (:class:`~sphgnn.nn.OrientedMeshConv`) applies one weight set per
triangle orientation class. In node order that costs, in every layer, a split into the classes, one
product each, a concatenation and a reordering back to node order. A :class:`GroupedLayout` keeps
a level's features as rows ``(class, sample, rank)`` instead: ``[B N, C]``, the rows of class 0 of
every sample first. Each class is then one contiguous block, so a layer is one gather of its
stencil rows and one batched product, and its output is already in the layout that the next layer
reads. Only the ends convert: :meth:`~GroupedLayout.pack` at the input,
:meth:`~GroupedLayout.unpack` at the outputs, and one gather each for pooling and unpooling. The
topology is built once and held as non-persistent buffers (they follow ``.to``); the indices for a
batch size are a few integer operations on them.

With one class (``orientation=None``, for shared-weight kernels) the rows are ``(sample, node)``:
packing is then a reshape, pooling a reshape and unpooling a ``repeat_interleave``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .functional import gather_inverse, gather_rows
from .stencil import NUM_SLOTS, LayoutStencil
from .tracing import is_exporting, is_traced

CHILDREN = 4


def _rows_of(orientation: Tensor | None, num_nodes: int, name: str) -> tuple[Tensor, ...]:
    """``(cls, rank, starts, counts)`` of a level: class and rank within the class of each node,
    first grouped position and size of each class."""
    if orientation is None:
        cls = torch.zeros(num_nodes, dtype=torch.long)
        counts = torch.tensor([num_nodes])
    else:
        if orientation.shape != (num_nodes,) or orientation.dtype.is_floating_point:
            raise ValueError(
                f"{name} must be an integer tensor of shape [{num_nodes}], "
                f"got {orientation.dtype} {list(orientation.shape)}"
            )
        cls = orientation.detach().cpu().long()
        if num_nodes and (int(cls.min()) < 0 or int(cls.max()) > 1):
            raise ValueError(f"{name} must hold classes 0 and 1")
        counts = torch.bincount(cls, minlength=2)
    starts = torch.cumsum(counts, 0) - counts
    order = torch.argsort(cls, stable=True)
    rank = torch.empty_like(order)
    rank[order] = torch.arange(num_nodes) - starts[cls[order]]
    return cls, rank, starts, counts


class GroupedLayout(torch.nn.Module):
    r"""The rows of one icosphere level's features, grouped by orientation class across the batch.

    Node :math:`u` of sample :math:`b` (of :math:`B`) is row

    .. math::
        \mathrm{row}(b, u) = s_{c(u)}\, B + b\, n_{c(u)} + r(u)

    where :math:`c(u)` is its class, :math:`n_c` the number of nodes of class :math:`c`,
    :math:`s_c` those of the classes before it, and :math:`r(u)` the rank of :math:`u` among the
    nodes of its class. The children of face :math:`p` on the finer level are faces
    :math:`4p .. 4p + 3`, as in every :class:`~sphgnn.graph.MeshHierarchy`.

    Args:
        nbr: ``[N, 3]`` full neighbour table of the level (``SphereGraph.nbr``).
        orientation: ``[N]`` class 0 / 1 of each node (``SphereGraph.orientation``), or ``None``
            for one class.
        parent_orientation: the orientation ``[N / 4]`` of the parent (coarser) level, to pool
            into it and unpool from it; with one class pass ``with_parent=True`` instead.
        with_parent: build the pooling and unpooling gathers (implied by
            ``parent_orientation``); ``False`` on the coarsest level.

    Shapes:
        - :meth:`pack`: ``[B, N, C] -> [B N, C]``; :meth:`unpack`: ``[B N, C] -> [B, N, C]``.
        - :meth:`stencil`: the :class:`~sphgnn.nn.LayoutStencil` of the ``B N`` rows.
        - :meth:`gather_children`: ``[B N, C] -> [B N, C]``, the 4 children of each row of the
          parent level's layout in turn (then :class:`~sphgnn.nn.MeshPool` reduces each 4);
          :meth:`gather_parents`: ``[B N / 4, C] -> [B N, C]``, each row's parent (copy
          unpooling).
    """

    def __init__(
        self,
        nbr: Tensor,
        orientation: Tensor | None = None,
        parent_orientation: Tensor | None = None,
        with_parent: bool = False,
    ):
        super().__init__()
        if nbr.dim() != 2 or nbr.size(1) != NUM_SLOTS or nbr.dtype.is_floating_point:
            raise ValueError(f"nbr must be an integer tensor [N, 3], got {list(nbr.shape)}")
        num_nodes = nbr.size(0)
        if nbr.numel() and (int(nbr.min()) < 0 or int(nbr.max()) >= num_nodes):
            raise ValueError(
                f"nbr must hold node indices 0..{num_nodes - 1} in every slot (a full neighbour "
                f"table), got {int(nbr.min())}..{int(nbr.max())}"
            )
        self.num_nodes, self.grouped = num_nodes, orientation is not None
        self._gathers: dict[tuple, tuple[Tensor, Tensor | None]] = {}
        level = _rows_of(orientation, num_nodes, "orientation")
        self.sizes = tuple(int(c) for c in level[3])
        order = torch.argsort(level[0], stable=True)  # the node at each grouped position
        own = torch.arange(num_nodes).unsqueeze(1)
        self._table("stencil", level, torch.cat([own, nbr.detach().cpu().long()], 1)[order])
        plain = _rows_of(None, num_nodes, "")  # node order: row b N + u
        self._table("pack", plain, order.unsqueeze(1))
        self._table("unpack", level, own)
        self.with_parent = with_parent or parent_orientation is not None
        if self.with_parent:
            if (parent_orientation is None) == self.grouped or num_nodes % CHILDREN:
                raise ValueError(
                    "parent_orientation must be the parent level's orientation [N / 4] when "
                    "orientation is given (and None when it is not); N must be divisible by 4"
                )
            parent = _rows_of(parent_orientation, num_nodes // CHILDREN, "parent_orientation")
            self.parent_sizes = tuple(int(c) for c in parent[3])
            parent_order = torch.argsort(parent[0], stable=True)
            children = parent_order.unsqueeze(1) * CHILDREN + torch.arange(CHILDREN)
            self._table("children", level, children)
            self._table("parents", parent, (order // CHILDREN).unsqueeze(1))

    def _table(self, name: str, target: tuple[Tensor, ...], nodes: Tensor) -> None:
        """Hold the gather ``name``: for each output position, the ``nodes`` [P, K] of ``target``
        to read, as the batch-free parts of their rows (see :meth:`_index`)."""
        cls, rank, starts, counts = target
        self.register_buffer(f"_{name}_start", starts[cls[nodes]], persistent=False)
        self.register_buffer(f"_{name}_count", counts[cls[nodes]], persistent=False)
        self.register_buffer(f"_{name}_rank", rank[nodes], persistent=False)

    def _index(self, name: str, batch: int, sizes: tuple[int, ...]) -> Tensor:
        """The flat row index of gather ``name`` for ``batch`` samples: output rows in the order
        ``(class, sample, rank)`` of ``sizes``, ``K`` target rows each."""
        start, count, rank = (getattr(self, f"_{name}_{k}") for k in ("start", "count", "rank"))
        samples = torch.arange(batch, device=start.device).view(-1, 1, 1)
        parts, first = [], 0
        for size in sizes:
            s = slice(first, first + size)
            parts.append(((start[s] * batch + rank[s]) + samples * count[s]).reshape(-1))
            first += size
        return parts[0] if len(parts) == 1 else torch.cat(parts)

    def _gather(
        self, name: str, batch: int, sizes: tuple[int, ...], rows: int
    ) -> tuple[Tensor, Tensor | None]:
        """Gather ``name``'s flat index for ``batch`` samples and its inverse
        (:func:`~sphgnn.nn.functional.gather_inverse` over ``rows`` source rows), kept per batch
        size and device: the inverse reads counts once. Traced code reads what an eager call
        kept (compiled: the C++ kernels' backward needs the inverse; exported: the index alone)
        and otherwise builds the index alone."""
        device = getattr(self, f"_{name}_start").device
        key = (name, batch, device)
        if is_traced():
            if is_exporting() or key not in self._gathers:
                return self._index(name, batch, sizes), None
            return self._gathers[key]
        if key not in self._gathers:
            index = self._index(name, batch, sizes)
            self._gathers[key] = index, gather_inverse(index, rows)
        return self._gathers[key]

    def stencil(self, batch: int) -> LayoutStencil:
        """The :class:`~sphgnn.nn.LayoutStencil` of ``batch`` samples in this layout (with its
        inverse: on a closed mesh every row is read by 4 stencils)."""
        index, inverse = self._gather("stencil", batch, self.sizes, batch * self.num_nodes)
        return LayoutStencil(index, self.sizes, inverse)

    def pack(self, x: Tensor) -> Tensor:
        """Node-order features ``[B, N, C]`` -> this layout's rows ``[B N, C]``."""
        if x.dim() != 3 or x.size(1) != self.num_nodes:
            raise ValueError(f"x must have shape [B, {self.num_nodes}, C], got {list(x.shape)}")
        flat = x.reshape(-1, x.size(-1))
        if not self.grouped:
            return flat
        return gather_rows(flat, *self._gather("pack", x.size(0), self.sizes, flat.size(0)))

    def unpack(self, rows: Tensor, batch: int) -> Tensor:
        """This layout's rows ``[B N, C]`` -> node-order features ``[B, N, C]``."""
        if not self.grouped:
            return rows.view(batch, self.num_nodes, -1)
        gather = self._gather("unpack", batch, (self.num_nodes,), rows.size(0))
        return gather_rows(rows, *gather).view(batch, self.num_nodes, -1)

    def gather_children(self, rows: Tensor, batch: int) -> Tensor:
        """The rows of each parent's 4 children, parent by parent in the parent level's layout:
        ``[B N, C]`` (then reduce each 4 consecutive rows)."""
        self._need_parent()
        if not self.grouped:
            return rows
        return gather_rows(rows, *self._gather("children", batch, self.parent_sizes, rows.size(0)))

    def gather_parents(self, rows: Tensor, batch: int) -> Tensor:
        """Copy unpooling: the parent level's rows ``[B N / 4, C]`` -> each row's parent's
        ``[B N, C]``."""
        self._need_parent()
        if not self.grouped:
            return rows.repeat_interleave(CHILDREN, dim=0)
        return gather_rows(rows, *self._gather("parents", batch, self.sizes, rows.size(0)))

    def _need_parent(self) -> None:
        if not self.with_parent:
            raise ValueError("this GroupedLayout was built without a parent level (with_parent)")

    def extra_repr(self) -> str:
        """Describe the nodes and class sizes in the module's repr."""
        return f"num_nodes={self.num_nodes}, sizes={self.sizes}"


__all__ = ["GroupedLayout"]
