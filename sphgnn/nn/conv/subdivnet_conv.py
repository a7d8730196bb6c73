"""SubdivNet's rotation-invariant face convolution, for the kernel ablation."""

from __future__ import annotations

import torch
from torch import Tensor

from .base import OrderedNeighbourConv


class SubdivNetConv(OrderedNeighbourConv):
    r"""SubdivNet's rotation-invariant face convolution (Hu et al., 2021), for the kernel ablation.

    .. math::
        \mathbf{x}'_i = \mathbf{W}_0 \mathbf{x}_i + \mathbf{W}_1 \sum_k \mathbf{x}_{n_k}
            + \mathbf{W}_2 \sum_k |\mathbf{x}_{n_{k+1}} - \mathbf{x}_{n_k}|
            + \mathbf{W}_3 \sum_k |\mathbf{x}_i - \mathbf{x}_{n_k}| + \mathbf{b}

    with :math:`k` cyclic over the three slots: invariant to any cyclic shift of the slots (and to
    reversing them), so the labelling does not matter.

    Args:
        in_channels (int): input features per node (``-1``: from the first input).
        out_channels (int): output features per node.
        bias (bool, optional): learn the additive bias :math:`\mathbf{b}` (default: :obj:`True`).
        **kwargs (optional): as :class:`MeshConv` (``check_slots``, ``cached``, ``init``, and
            :class:`torch_geometric.nn.conv.MessagePassing`'s arguments).

    Shapes:
        - **input:** ``x`` :math:`(|\mathcal{V}|, F_{in})`, ``edge_index``
          :math:`(2, |\mathcal{E}|)`, ``edge_type`` :math:`(|\mathcal{E}|)`; or ``x``
          :math:`(*, |\mathcal{V}|, F_{in})` with ``nbr`` :math:`(|\mathcal{V}|, 3)` or a
          :class:`Stencil`.
        - **output:** :math:`(*, |\mathcal{V}|, F_{out})`.
    """

    def combine(self, stencil: Tensor) -> Tensor:
        """The four invariant terms of the formula, concatenated: ``[..., N, 4 * C]``."""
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


__all__ = ["SubdivNetConv"]
