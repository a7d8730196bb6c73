"""The base layer: :class:`OrderedNeighbourConv` builds each node's ordered stencil (generic
message passing, or the fast gather of a :class:`~sphgnn.nn.stencil.Stencil`) and leaves the
combination to its subclasses."""

from __future__ import annotations

import math
import warnings

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.nn.parameter import is_lazy
from torch_geometric.nn import MessagePassing
from torch_scatter import scatter

from ... import backend
from ..functional import class_linear, fused_stencil_linear, gather_rows
from ..stencil import NUM_SLOTS, LayoutStencil, Stencil, build_stencil, validate_slots
from ..tracing import is_traced


def _chunked_inference(x: Tensor, num_rows: int) -> bool:
    """Whether the layout path may gather and multiply in chunks: no autograd, no autocast, not
    traced (``torch.compile`` / ``torch.export`` see the one-gather form), a CPU tensor, and at
    least two chunks of rows."""
    if is_traced():
        return False  # first: the row count may be symbolic there, and comparing it would guard
    return (
        backend.chunk_rows > 0
        and x.device.type == "cpu"
        and not torch.is_grad_enabled()
        and not torch.is_autocast_enabled("cpu")
        and num_rows >= 2 * backend.chunk_rows
    )


INITS = ("torch", "glorot")
r"""Weight initialisations of the mesh convolutions: ``"torch"`` (``Linear``'s own: uniform with
bound :math:`1 / \sqrt{4 C_{in}}`, the bias likewise) or ``"glorot"`` (PyG's, as ``RGCNConv``
initialises each relation's weights: uniform with bound :math:`\sqrt{6 / (C_{in} + C_{out})}` for
every slot's matrix, zero bias)."""


class OrderedNeighbourConv(MessagePassing):
    """Base class: gathers the ordered stencil ``[..., N, 4, C]``; :meth:`combine` maps it to
    ``4 * in_channels`` features that one ``Linear`` per orientation class turns into the output.

    ``num_orientations = 1`` shares one weight set between all nodes; with ``2`` every node takes
    the weights of its orientation class (``orientation`` on the generic path, a grouped
    :class:`Stencil` on the fast path). The weights of class ``o`` are the rows
    ``o * out_channels .. (o + 1) * out_channels - 1`` of ``self.lin``.

    ``cached`` keeps the stencil built from the first ``nbr=`` call and reuses it (PyG's
    ``cached=True``: for a layer that always sees one graph; :meth:`reset_parameters` drops it), so
    that later calls, compiled or exported too, build nothing.

    ``check_slots`` validates ``edge_type`` on every generic call (slots 0..2, at most one edge per
    slot and node): three reads of tensor values, so host syncs on a GPU and graph breaks under
    ``torch.compile``. Graphs built by :mod:`sphgnn.graph` are valid by construction: pass
    ``check_slots=False`` in hot loops (after :func:`validate_slots` once, for graphs of your own).

    ``init`` picks the weights' initialisation (:data:`INITS`: ``"torch"``, the default, or PyG's
    ``"glorot"``); :meth:`reset_parameters` applies it.
    """

    num_orientations: int = 1
    """Weight sets: 1 shared, or 2 (one per orientation class)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        bias: bool = True,
        num_orientations: int = 1,
        check_slots: bool = True,
        cached: bool = False,
        init: str = "torch",
        **kwargs,
    ):
        if init not in INITS:
            raise ValueError(f"init must be one of {INITS}, got {init!r}")
        if kwargs.setdefault("aggr", "sum") not in ("sum", "add"):
            raise ValueError(
                f"{type(self).__name__} fills one slot per edge: aggr must be 'sum', got "
                f"{kwargs['aggr']!r}"
            )
        if kwargs.setdefault("flow", "source_to_target") != "source_to_target":
            raise ValueError(
                f"{type(self).__name__}: flow must be 'source_to_target' (messages run "
                f"edge_index[0] -> edge_index[1]), got {kwargs['flow']!r}"
            )
        super().__init__(**kwargs)
        if (in_channels <= 0 and in_channels != -1) or out_channels <= 0:
            raise ValueError(f"channels must be positive, got in={in_channels}, out={out_channels}")
        if num_orientations not in (1, 2):
            raise ValueError(f"num_orientations must be 1 or 2, got {num_orientations!r}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.num_orientations = num_orientations
        self.check_slots = check_slots
        self.cached = cached
        self.init = init
        self._cached_stencil: Stencil | None = None
        self._classes_seen = False  # whether the first input's orientation classes were checked
        if in_channels == -1:  # lazy, as PyG's layers: sized by the first input
            self.lin = torch.nn.LazyLinear(num_orientations * out_channels, bias=bias)
        else:
            self.lin = torch.nn.Linear(4 * in_channels, num_orientations * out_channels, bias=bias)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Reinitialise the base class's state and the weights of ``self.lin`` by ``init``
        (:data:`INITS`; a lazy layer's when its first input sizes it)."""
        super().reset_parameters()
        self._cached_stencil = None
        if not hasattr(self, "lin") or is_lazy(self.lin.weight):
            return
        if self.init == "torch":
            self.lin.reset_parameters()
            return
        bound = math.sqrt(6.0 / (self.in_channels + self.out_channels))
        with torch.no_grad():
            self.lin.weight.uniform_(-bound, bound)
            if self.lin.bias is not None:
                self.lin.bias.zero_()

    def forward(
        self,
        x: Tensor,
        edge_index: Tensor | None = None,
        edge_type: Tensor | None = None,
        nbr: Tensor | None = None,
        stencil: Stencil | LayoutStencil | Tensor | None = None,
        orientation: Tensor | None = None,
    ) -> Tensor:
        """
        Args:
            x: node features ``[N, in_channels]`` (``[..., N, in_channels]`` with a
                :class:`Stencil`; a :class:`GroupedLayout`'s rows ``[M, in_channels]`` with its
                :class:`LayoutStencil`).
            edge_index: ``[2, E]``, messages flow ``edge_index[0] -> edge_index[1]``.
            edge_type: ``[E]``, the slot 0..2 of each edge.
            nbr: ``[N, 3]`` full neighbour table: the fast path (``edge_index`` is then ignored).
            stencil: :func:`build_stencil` precomputed (or a plain :func:`stencil_index` when the
                layer has one orientation), for callers that reuse it, or
                ``GroupedLayout.stencil``: the fast paths.
            orientation: ``[N]`` orientation class 0 / 1 of each node (``SphereGraph.orientation``);
                required with ``num_orientations = 2`` unless ``stencil`` carries it.

        Returns:
            ``[..., N, out_channels]`` (the layout's rows ``[R, out_channels]`` with a
            :class:`LayoutStencil`).
        """
        if not isinstance(x, Tensor):
            raise ValueError(
                f"{type(self).__name__}: x must be one tensor of node features; bipartite "
                f"(x_src, x_dst) input is not supported (a face's slots are faces), "
                f"got {type(x).__name__}"
            )
        if self.in_channels == -1:  # the first input sizes a lazy layer
            self.in_channels = x.size(-1)
            fresh = is_lazy(self.lin.weight)  # not loaded from a state dict meanwhile
            self.lin.initialize_parameters(x.new_empty(0, 4 * self.in_channels))  # torch's init
            if fresh and self.init != "torch":
                self.reset_parameters()
        if x.size(-1) != self.in_channels:
            raise ValueError(
                f"{type(self).__name__}: x must have {self.in_channels} channels in its last dim, "
                f"got shape {list(x.shape)}"
            )
        if isinstance(stencil, LayoutStencil):
            return self._layout_rows(x, stencil)
        if stencil is None and nbr is not None and self._cached_stencil is not None:
            stencil = self._cached_stencil
        elif stencil is None and nbr is not None:
            self._need_orientation(orientation)
            grouped = self.num_orientations > 1
            stencil = build_stencil(nbr, orientation if grouped else None, self.num_orientations)
            if self.cached:
                self._cached_stencil = stencil
        if isinstance(stencil, Tensor):
            stencil = Stencil(stencil, (stencil.numel() // 4,))
        if stencil is not None:
            return self._node_order(x, stencil)
        return self._generic(x, edge_index, edge_type, orientation)

    # ------------------------------------------------------------------------ execution paths
    # _generic is the specification; every other path gives its numbers (sphgnn.testing
    # .assert_paths_agree checks them against it and against the formula).

    def _generic(
        self,
        x: Tensor,
        edge_index: Tensor | None,
        edge_type: Tensor | None,
        orientation: Tensor | None,
    ) -> Tensor:
        """Any graph with slots: messages ``x_j`` scattered into slot ``edge_type`` of their
        target (an empty slot reads zeros), one product per class for every node."""
        if edge_index is None or edge_type is None:
            raise ValueError(f"{type(self).__name__} needs edge_index and edge_type, or nbr")
        if (
            not isinstance(edge_index, Tensor)
            or edge_index.layout != torch.strided
            or edge_index.dim() != 2
            or edge_index.size(0) != 2
        ):
            raise ValueError(
                f"{type(self).__name__}: edge_index must be a dense [2, E] index tensor beside "
                f"edge_type (a sparse adjacency carries no slots), got {type(edge_index).__name__}"
                + (f" {list(edge_index.shape)}" if isinstance(edge_index, Tensor) else "")
            )
        if x.dim() != 2:
            raise ValueError(f"x must have shape [N, C] with edge_index, got {list(x.shape)}")
        if self.check_slots:
            validate_slots(edge_index, edge_type, x.size(0))
        slots = self.propagate(edge_index, x=x, edge_type=edge_type)
        stencil_rows = torch.cat([x.unsqueeze(1), slots.view(-1, NUM_SLOTS, x.size(1))], dim=1)
        h = self.combine(stencil_rows)
        if self.num_orientations == 1:
            return self.lin(h)
        self._need_orientation(orientation)
        if orientation.shape != (x.size(0),):
            raise ValueError(
                f"orientation must have shape [N] = [{x.size(0)}], got {list(orientation.shape)}"
            )
        self._warn_one_class(orientation)
        # one product per class for every node, then each node keeps its own class's (no host sync)
        out = torch.stack(
            [F.linear(h, *self._class_weights(o)) for o in range(self.num_orientations)]
        )
        return out.gather(0, orientation.view(1, -1, 1).expand(1, -1, self.out_channels)).squeeze(0)

    def _layout_rows(self, x: Tensor, stencil: LayoutStencil) -> Tensor:
        """A :class:`GroupedLayout`'s rows: the fused C++ kernel where it runs
        (``sphgnn.backend.stencil_linear``); else one gather (its backward a gather too, with the
        stencil's inverse), one product per class block; chunked without autograd."""
        if x.dim() != 2 or stencil.index.numel() != 4 * x.size(0):
            raise ValueError(
                f"{type(self).__name__}: a LayoutStencil (GroupedLayout.stencil) takes the "
                f"layout's rows [{stencil.index.numel() // 4}, C] (GroupedLayout.pack), got x of "
                f"shape {list(x.shape)}"
            )
        self._warn_one_class(stencil.sizes)
        batch = stencil.index.numel() // (4 * sum(stencil.sizes))
        blocks = tuple(batch * size for size in stencil.sizes)
        if self._fusable(stencil):  # one C++ kernel: the stencils never gathered into a tensor
            out = fused_stencil_linear(
                x,
                stencil.index,
                stencil.inverse,
                self.lin.weight,
                self.lin.bias,
                self.num_orientations,
            )
            if out is not None:
                return out
        if _chunked_inference(x, stencil.index.numel() // 4):
            return self._chunked(x, stencil.index, blocks)
        rows = gather_rows(x, stencil.index, stencil.inverse)
        return self._per_class(self.combine(rows.view(-1, 4, x.size(1))), blocks, stencil.sizes)

    def _fusable(self, stencil: LayoutStencil) -> bool:
        """Whether the layout path may fuse the gather with the product: :meth:`combine`
        concatenates the four rows (marked ``combine.concatenates``; a subclass that overrides it
        is not), and the classes are equal blocks, one per weight set (or the weights shared)."""
        if not getattr(type(self).combine, "concatenates", False):
            return False
        return self.num_orientations == 1 or (
            len(stencil.sizes) == self.num_orientations and len(set(stencil.sizes)) == 1
        )

    def _node_order(self, x: Tensor, stencil: Stencil) -> Tensor:
        """Node-order features ``[..., N, C]`` and a :class:`Stencil`: one gather of the whole
        batch, or one per class when the classes are unequal."""
        num_nodes = x.size(-2)
        if stencil.index.numel() != 4 * num_nodes:
            raise ValueError(
                f"nbr must have one row per node: {num_nodes} nodes, "
                f"got {stencil.index.numel() // 4} rows"
            )
        grouped = stencil.restore is not None
        if self.num_orientations > 1 and not grouped:
            raise ValueError(
                f"{type(self).__name__} has {self.num_orientations} orientation classes: its "
                "stencil must be built with orientation (build_stencil(nbr, orientation))"
            )
        self._warn_one_class(stencil.sizes)
        if self.num_orientations > 1 and len(set(stencil.sizes)) > 1:
            return self._unequal_classes(x, stencil)
        return self._batch_gather(x, stencil)

    def _unequal_classes(self, x: Tensor, stencil: Stencil) -> Tensor:
        """Classes of unequal sizes (a general mesh): one gather, one product per class."""
        rows = x.index_select(-2, stencil.index).unflatten(-2, (x.size(-2), 4))
        out = self._per_class(self.combine(rows), stencil.sizes, stencil.sizes)
        return out.index_select(-2, stencil.restore)

    def _batch_gather(self, x: Tensor, stencil: Stencil) -> Tensor:
        """Equal classes (or one): one flat gather of the whole batch, its rows ordered
        (class, sample, node) so that each class is one block of one product, then back to node
        order."""
        lead, (num_nodes, channels) = x.shape[:-2], x.shape[-2:]
        batch = math.prod(lead)
        grouped = stencil.restore is not None
        classes = len(stencil.sizes) if grouped and self.num_orientations > 1 else 1
        per_class = num_nodes // classes
        index = stencil.index.view(classes, 1, -1) + (
            torch.arange(batch, device=x.device) * num_nodes
        ).view(1, -1, 1)
        rows = x.reshape(-1, channels).index_select(0, index.reshape(-1))
        out = self._per_class(
            self.combine(rows.view(-1, 4, channels)), (batch * per_class,) * classes, (1,) * classes
        )
        if not grouped:
            return out.view(*lead, num_nodes, self.out_channels)
        # back to node order: node u of sample b is row (class(u), b, rank(u))
        cls, rank = stencil.restore // per_class, stencil.restore % per_class
        back = (cls * (batch * per_class) + rank).view(1, -1) + (
            torch.arange(batch, device=x.device) * per_class
        ).view(-1, 1)
        return out.index_select(0, back.reshape(-1)).view(*lead, num_nodes, self.out_channels)

    def _warn_one_class(self, classes: Tensor | tuple[int, ...]) -> None:
        """Warn once (on the first input, outside tracing) when an orientation-aware layer sees a
        single orientation class (``orientation`` values, or a stencil's class sizes): it then
        trains one weight set, as :class:`MeshConv` would (e.g. on a plain mesh's dual graph)."""
        if self.num_orientations == 1 or self._classes_seen:
            return
        if is_traced():
            return
        self._classes_seen = True
        if isinstance(classes, Tensor):
            present = int(torch.unique(classes).numel())
        else:
            present = sum(1 for size in classes if size)
        if present < 2:
            warnings.warn(
                f"{type(self).__name__} sees one orientation class only: it trains one weight set "
                "of its two, as MeshConv would (a plain mesh's dual graph has one class; "
                "MeshDualGraph(labelling='north') and the hierarchies have two)",
                stacklevel=3,
            )

    def _need_orientation(self, orientation: Tensor | None) -> None:
        if self.num_orientations > 1 and orientation is None:
            raise ValueError(
                f"{type(self).__name__} has {self.num_orientations} orientation classes: pass "
                "orientation (e.g. SphereGraph.orientation) or a stencil built with it"
            )

    def _class_weights(self, o: int) -> tuple[Tensor, Tensor | None]:
        rows = slice(o * self.out_channels, (o + 1) * self.out_channels)
        return self.lin.weight[rows], None if self.lin.bias is None else self.lin.bias[rows]

    def _chunked(self, x: Tensor, index: Tensor, blocks: tuple[int, ...]) -> Tensor:
        """The layout path without autograd, ``sphgnn.backend.chunk_rows`` output rows at a time:
        gather their stencils into one reused buffer, then one product straight into the output's
        rows, so that each gathered chunk is still in cache when it is multiplied (no ``[R, 4 C]``
        stencil tensor is ever made)."""
        channels, num_rows = x.size(1), index.numel() // 4
        out = x.new_empty(num_rows, self.out_channels)
        chunk = backend.chunk_rows
        buffer = x.new_empty(4 * chunk, channels)
        if self.num_orientations == 1:  # shared weights: the classes are one block
            blocks = (num_rows,)
        first = 0
        for o, size in enumerate(blocks):
            weight, bias = self._class_weights(o)  # the whole Linear with shared weights
            for start in range(first, first + size, chunk):
                stop = min(start + chunk, first + size)
                part = buffer[: 4 * (stop - start)]
                torch.index_select(x, 0, index[4 * start : 4 * stop], out=part)
                h = self.combine(part.view(stop - start, 4, channels))
                if bias is None:
                    torch.mm(h, weight.t(), out=out[start:stop])
                else:
                    torch.addmm(bias, h, weight.t(), out=out[start:stop])
            first += size
        return out

    def _per_class(self, h: Tensor, sizes: tuple[int, ...], shares: tuple[int, ...]) -> Tensor:
        """``h`` ``[..., R, 4 C_in]``, its rows in class blocks of ``sizes`` -> ``[..., R, C_out]``,
        each block by its class's weights: one batched product when the blocks are equal, which
        ``shares`` (plain ints, in proportion to ``sizes``) tells without comparing the sizes (they
        may be symbolic under ``torch.export``)."""
        if self.num_orientations == 1:
            return self.lin(h)
        if len(sizes) != self.num_orientations:
            raise ValueError(
                f"stencil has {len(sizes)} orientation classes, "
                f"{type(self).__name__} {self.num_orientations}"
            )
        if len(set(shares)) == 1 and h.dim() == 2:
            return class_linear(h, self.lin.weight, self.lin.bias, len(sizes))
        parts = h.split(list(sizes), dim=-2)
        return torch.cat(
            [F.linear(p, *self._class_weights(o)) for o, p in enumerate(parts)], dim=-2
        )

    def message(self, x_j: Tensor) -> Tensor:
        """Send the source's features ``x_j`` unchanged."""
        return x_j

    def aggregate(
        self, inputs: Tensor, index: Tensor, edge_type: Tensor, dim_size: int | None = None
    ) -> Tensor:
        """Sum each message into slot ``edge_type`` of its target: ``[N * 3, C]`` slot rows."""
        # slot buffer [N * 3, C]: row 3 i + k holds the message of the edge into i with slot k
        size = None if dim_size is None else dim_size * NUM_SLOTS
        return scatter(inputs, index * NUM_SLOTS + edge_type, dim=0, dim_size=size, reduce="sum")

    def combine(self, stencil: Tensor) -> Tensor:
        """``[..., N, 4, in_channels] -> [..., N, 4 * in_channels]`` features for ``self.lin``."""
        raise NotImplementedError

    def __repr__(self) -> str:
        extra = f", num_orientations={self.num_orientations}" if self.num_orientations > 1 else ""
        extra += f", init={self.init!r}" if self.init != "torch" else ""
        return f"{type(self).__name__}({self.in_channels}, {self.out_channels}{extra})"


__all__ = ["INITS", "OrderedNeighbourConv"]
