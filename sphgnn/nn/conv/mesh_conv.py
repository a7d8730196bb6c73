"""SphereDepth's mesh convolution (paper, Eq. (2)) and its orientation-aware form."""

from __future__ import annotations

from torch import Tensor

from .base import OrderedNeighbourConv


class MeshConv(OrderedNeighbourConv):
    r"""SphereDepth's mesh convolution: one weight matrix per neighbour slot (paper, Eq. (2)).

    .. math::
        \mathbf{x}'_i = \mathbf{W}_0 \mathbf{x}_i + \sum_{k=1}^{3} \mathbf{W}_k \mathbf{x}_{n_k(i)}
            + \mathbf{b}

    where :math:`n_k(i)` is the source of the edge into :math:`i` with ``edge_type == k - 1``. Not
    invariant to the order of the slots (unlike :class:`SubdivNetConv`): the slot labelling of the
    graph matters (see :mod:`sphgnn.mesh`).

    Args:
        in_channels (int): input features per node, or ``-1`` to take them from the first input
            (lazy, as PyG's layers).
        out_channels (int): output features per node.
        bias (bool, optional): learn the additive bias :math:`\mathbf{b}` (default: :obj:`True`).
        num_orientations (int, optional): 1 (the paper: one weight set for every face) or 2 (one
            per orientation class; :class:`OrientedMeshConv`) (default: :obj:`1`).
        check_slots (bool, optional): validate ``edge_type`` on every generic call (default:
            :obj:`True`; see :class:`OrderedNeighbourConv`).
        cached (bool, optional): keep the stencil of the first ``nbr=`` call for every later
            one, for a layer that sees one graph (default: :obj:`False`).
        init (str, optional): ``"torch"`` (``Linear``'s initialisation) or ``"glorot"`` (PyG's:
            glorot weights, zero bias; :data:`~sphgnn.nn.conv.INITS`) (default: ``"torch"``).
        **kwargs (optional): additional arguments of
            :class:`torch_geometric.nn.conv.MessagePassing` (``aggr`` must stay ``"sum"``).

    Shapes:
        - **input:** ``x`` :math:`(|\mathcal{V}|, F_{in})`, ``edge_index``
          :math:`(2, |\mathcal{E}|)`, ``edge_type`` :math:`(|\mathcal{E}|)`; or ``x``
          :math:`(*, |\mathcal{V}|, F_{in})` with ``nbr`` :math:`(|\mathcal{V}|, 3)`.
        - **output:** :math:`(*, |\mathcal{V}|, F_{out})`.
    """

    @property
    def weight(self) -> Tensor:
        """The slot weights ``[num_orientations, 4, out_channels, in_channels]`` (``W_0``: the
        node)."""
        w = self.lin.weight.view(self.num_orientations, self.out_channels, 4, self.in_channels)
        return w.transpose(1, 2)

    @property
    def bias(self) -> Tensor | None:
        """``[num_orientations, out_channels]`` or ``None``."""
        return (
            None
            if self.lin.bias is None
            else self.lin.bias.view(self.num_orientations, self.out_channels)
        )

    def combine(self, stencil: Tensor) -> Tensor:
        """Concatenate the four stencil rows: ``[..., N, 4, C] -> [..., N, 4 * C]``."""
        return stencil.flatten(-2)

    combine.concatenates = True  # the layout path may fuse gather and product (base._fusable)


class OrientedMeshConv(MeshConv):
    r"""The orientation-aware mesh convolution: :class:`MeshConv` with one weight set per triangle
    orientation class :math:`o(i) \in \{0, 1\}` (upright, inverted).

    .. math::
        \mathbf{x}'_i = \mathbf{W}^{o(i)}_0 \mathbf{x}_i
            + \sum_{k=1}^{3} \mathbf{W}^{o(i)}_k \mathbf{x}_{n_k(i)} + \mathbf{b}^{o(i)}

    An inverted face's stencil is its upright neighbour's turned by 180 degrees, so with shared
    weights any odd filter (a gradient, an edge) changes sign from face to face; here each class
    learns its own. With the ``"north"`` labelling of :mod:`sphgnn.mesh` both classes also share one
    up across the whole sphere. The class comes from ``orientation`` (generic path, e.g.
    ``SphereGraph.orientation``) or a :class:`Stencil` built with it (fast path: nodes grouped by
    class, one matrix product per class).

    Args:
        in_channels (int): input features per node (``-1``: from the first input).
        out_channels (int): output features per node.
        bias (bool, optional): learn the additive biases (default: :obj:`True`).
        **kwargs (optional): as :class:`MeshConv` (``check_slots``, ``cached``, ``init``, and
            :class:`torch_geometric.nn.conv.MessagePassing`'s arguments).

    Shapes:
        - **input:** as :class:`MeshConv`, plus ``orientation`` :math:`(|\mathcal{V}|)`
          (int, 0 or 1) unless ``stencil`` carries it.
        - **output:** :math:`(*, |\mathcal{V}|, F_{out})`.
    """

    num_orientations = 2

    def __init__(self, in_channels: int, out_channels: int, bias: bool = True, **kwargs):
        super().__init__(in_channels, out_channels, bias=bias, num_orientations=2, **kwargs)


__all__ = ["MeshConv", "OrientedMeshConv"]
