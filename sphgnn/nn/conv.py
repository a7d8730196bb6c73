"""Ordered-neighbour mesh convolutions as PyG ``MessagePassing`` layers.

Every node ``i`` has up to three neighbours in *slots* 0..2: the source ``j`` of the edge
``j -> i`` whose ``edge_type`` is ``k`` fills slot ``k`` (at most one edge per slot and node; an
empty slot reads zeros). The layers first build the stencil ``[x_i, x_n1(i), x_n2(i), x_n3(i)]``
and then combine it; they differ only in the combination.

Two ways to build the stencil give the same numbers:

* generic: ``forward(x, edge_index, edge_type)`` on any graph with slots, as a message passing
  (messages ``x_j`` scattered into slot ``edge_type`` of their target); edge order is irrelevant.
* fast: ``forward(x, nbr=nbr)`` for graphs where every node has all three slots, as on the
  icosphere (``nbr`` [N, 3] from :func:`sphgnn.graph.sphere_graph`): one gather, no scatter.
  ``x`` may then carry leading batch dimensions, ``[..., N, C]``, all sharing one ``nbr``.
"""
from __future__ import annotations

import torch
from torch import Tensor
from torch_geometric.nn import MessagePassing
from torch_scatter import scatter

NUM_SLOTS = 3


def stencil_index(nbr: Tensor) -> Tensor:
    """``[N, 3]`` neighbour table -> flat gather index ``[4N]`` of ``(i, n1(i), n2(i), n3(i))``."""
    if nbr.dim() != 2 or nbr.size(1) != NUM_SLOTS:
        raise ValueError(f"nbr must have shape [N, 3], got {list(nbr.shape)}")
    own = torch.arange(nbr.size(0), device=nbr.device, dtype=nbr.dtype).unsqueeze(1)
    return torch.cat([own, nbr], dim=1).reshape(-1)


class OrderedNeighbourConv(MessagePassing):
    """Base class: gathers the ordered stencil ``[..., N, 4, C]``; :meth:`combine` maps it to
    ``4 * in_channels`` features that one ``Linear`` (``self.lin``) turns into the output."""

    def __init__(self, in_channels: int, out_channels: int, bias: bool = True, **kwargs):
        kwargs.setdefault("aggr", "sum")
        super().__init__(**kwargs)
        if in_channels <= 0 or out_channels <= 0:
            raise ValueError(f"channels must be positive, got in={in_channels}, out={out_channels}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.lin = torch.nn.Linear(4 * in_channels, out_channels, bias=bias)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        super().reset_parameters()
        if hasattr(self, "lin"):
            self.lin.reset_parameters()

    def forward(
        self,
        x: Tensor,
        edge_index: Tensor | None = None,
        edge_type: Tensor | None = None,
        nbr: Tensor | None = None,
        gather_index: Tensor | None = None,
    ) -> Tensor:
        """
        Args:
            x: node features ``[N, in_channels]`` (``[..., N, in_channels]`` on the fast path).
            edge_index: ``[2, E]``, messages flow ``edge_index[0] -> edge_index[1]``.
            edge_type: ``[E]``, the slot 0..2 of each edge.
            nbr: ``[N, 3]`` full neighbour table: the fast path (``edge_index`` is then ignored).
            gather_index: ``stencil_index(nbr)`` precomputed, for callers that reuse it.

        Returns:
            ``[..., N, out_channels]``.
        """
        if x.size(-1) != self.in_channels:
            raise ValueError(
                f"{type(self).__name__}: x must have {self.in_channels} channels in its last dim, "
                f"got shape {list(x.shape)}"
            )
        if gather_index is None and nbr is not None:
            gather_index = stencil_index(nbr)
        if gather_index is not None:
            num_nodes = x.size(-2)
            if gather_index.numel() != 4 * num_nodes:
                raise ValueError(f"nbr must have one row per node: {num_nodes} nodes, "
                                 f"got {gather_index.numel() // 4} rows")
            stencil = x.index_select(-2, gather_index).unflatten(-2, (num_nodes, 4))
            return self.lin(self.combine(stencil))
        if edge_index is None or edge_type is None:
            raise ValueError(f"{type(self).__name__} needs edge_index and edge_type, or nbr")
        if x.dim() != 2:
            raise ValueError(f"x must have shape [N, C] with edge_index, got {list(x.shape)}")
        slots = self.propagate(edge_index, x=x, edge_type=self._check_slots(edge_index, edge_type, x.size(0)))
        stencil = torch.cat([x.unsqueeze(1), slots.view(-1, NUM_SLOTS, x.size(1))], dim=1)
        return self.lin(self.combine(stencil))

    @staticmethod
    def _check_slots(edge_index: Tensor, edge_type: Tensor, num_nodes: int) -> Tensor:
        if edge_type.dim() != 1 or edge_type.numel() != edge_index.size(1):
            raise ValueError(
                f"edge_type must have shape [E] = [{edge_index.size(1)}], got {list(edge_type.shape)}"
            )
        if edge_type.numel():
            if int(edge_type.min()) < 0 or int(edge_type.max()) >= NUM_SLOTS:
                raise ValueError("edge_type must hold slots 0, 1 or 2")
            key = edge_index[1] * NUM_SLOTS + edge_type
            if int(torch.bincount(key, minlength=num_nodes * NUM_SLOTS).max()) > 1:
                raise ValueError("each node may have at most one incoming edge per slot (edge_type)")
        return edge_type

    def message(self, x_j: Tensor) -> Tensor:
        return x_j

    def aggregate(self, inputs: Tensor, index: Tensor, edge_type: Tensor, dim_size: int | None = None) -> Tensor:
        # slot buffer [N * 3, C]: row 3 i + k holds the message of the edge into i with slot k
        size = None if dim_size is None else dim_size * NUM_SLOTS
        return scatter(inputs, index * NUM_SLOTS + edge_type, dim=0, dim_size=size, reduce="sum")

    def combine(self, stencil: Tensor) -> Tensor:
        """``[..., N, 4, in_channels] -> [..., N, 4 * in_channels]`` features for ``self.lin``."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.in_channels}, {self.out_channels})"


class MeshConv(OrderedNeighbourConv):
    r"""SphereDepth's mesh convolution: one weight matrix per neighbour slot (paper, Eq. (2)).

    .. math::
        \mathbf{x}'_i = \mathbf{W}_0 \mathbf{x}_i + \sum_{k=1}^{3} \mathbf{W}_k \mathbf{x}_{n_k(i)} + \mathbf{b}

    where :math:`n_k(i)` is the source of the edge into :math:`i` with ``edge_type == k - 1``. Not
    invariant to the order of the slots (unlike :class:`SubdivNetConv`): the slot labelling of the
    graph matters (see :mod:`sphgnn.mesh`).

    Args:
        in_channels: input features per node.
        out_channels: output features per node.
        bias: learn the additive bias :math:`\mathbf{b}`.

    Shapes:
        - **input:** ``x`` :math:`(|\mathcal{V}|, F_{in})`, ``edge_index`` :math:`(2, |\mathcal{E}|)`,
          ``edge_type`` :math:`(|\mathcal{E}|)`; or ``x`` :math:`(*, |\mathcal{V}|, F_{in})` with
          ``nbr`` :math:`(|\mathcal{V}|, 3)`.
        - **output:** :math:`(*, |\mathcal{V}|, F_{out})`.
    """

    @property
    def weight(self) -> Tensor:
        """The four slot weights ``[4, out_channels, in_channels]`` (``W_0`` is the node itself)."""
        return self.lin.weight.view(self.out_channels, 4, self.in_channels).transpose(0, 1)

    @property
    def bias(self) -> Tensor | None:
        return self.lin.bias

    def combine(self, stencil: Tensor) -> Tensor:
        return stencil.flatten(-2)


class SubdivNetConv(OrderedNeighbourConv):
    r"""SubdivNet's rotation-invariant face convolution (Hu et al., 2021), for the kernel ablation.

    .. math::
        \mathbf{x}'_i = \mathbf{W}_0 \mathbf{x}_i + \mathbf{W}_1 \sum_k \mathbf{x}_{n_k}
            + \mathbf{W}_2 \sum_k |\mathbf{x}_{n_{k+1}} - \mathbf{x}_{n_k}|
            + \mathbf{W}_3 \sum_k |\mathbf{x}_i - \mathbf{x}_{n_k}| + \mathbf{b}

    with :math:`k` cyclic over the three slots: invariant to any cyclic shift of the slots (and to
    reversing them). Arguments and shapes as :class:`MeshConv`.
    """

    def combine(self, stencil: Tensor) -> Tensor:
        own, nb = stencil[..., 0, :], stencil[..., 1:, :]
        return torch.cat(
            [
                own,
                nb.sum(-2),
                (nb.roll(-1, dims=-2) - nb).abs().sum(-2),
                (own.unsqueeze(-2) - nb).abs().sum(-2),
            ],
            dim=-1,
        )


__all__ = ["MeshConv", "OrderedNeighbourConv", "SubdivNetConv", "stencil_index"]
