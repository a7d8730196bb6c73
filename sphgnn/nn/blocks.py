"""Blocks of the SphereDepth UNet (supplementary, network table): ``convb`` and ``dconv``.

They take the graph like the convolutions do (:class:`sphgnn.nn.conv.OrderedNeighbourConv`):
``(x, edge_index, edge_type[, orientation])`` on any graph with slots, or ``nbr`` / ``stencil``
on the sphere, where ``x`` may be a dense batch ``[B, F, C]`` (no loop over ``B``).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

import torch
from torch import Tensor

from .. import backend
from . import kernels
from .conv import MeshConv, OrderedNeighbourConv, OrientedMeshConv, SubdivNetConv
from .functional import batch_norm_act
from .stencil import LayoutStencil, Stencil, build_stencil
from .tracing import is_exporting

KERNELS: dict[str, type[OrderedNeighbourConv]] = {
    "mesh": MeshConv,
    "oriented": OrientedMeshConv,
    "subdivnet": SubdivNetConv,
}
"""``"mesh"``: SphereDepth's kernel (one weight set); ``"oriented"``: one weight set per orientation
class (:class:`~sphgnn.nn.OrientedMeshConv`); ``"subdivnet"``: the rotation-invariant kernel of
Table 3."""


def conv_class(kernel: str) -> type[OrderedNeighbourConv]:
    """The convolution class of a kernel name in :data:`KERNELS`."""
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {sorted(KERNELS)}, got {kernel!r}")
    return KERNELS[kernel]


_RECOMPUTING: ContextVar[bool] = ContextVar("sphgnn_recomputing", default=False)


def _recomputing() -> bool:
    """Inside :func:`recomputation`; never under ``torch.compile``, where the recomputation is
    the compiler's, which updates nothing twice (and the flag is not traceable)."""
    return not torch.compiler.is_compiling() and _RECOMPUTING.get()


@contextmanager
def recomputation() -> Iterator[None]:
    """Marks the recomputation of activation checkpointing: :class:`NodeBatchNorm` then normalises
    with the batch statistics as before but does not update its running statistics a second
    time."""
    token = _RECOMPUTING.set(True)
    try:
        yield
    finally:
        _RECOMPUTING.reset(token)


def _rows(x: Tensor) -> Tensor:
    """``[..., C]`` as ``[rows, C]``; a 2-D tensor itself, not a view of it (a view's gradient is
    a view too, which autograd cannot add another gradient into in place)."""
    return x if x.dim() == 2 else x.reshape(-1, x.size(-1))


def _like(y: Tensor, x: Tensor) -> Tensor:
    """``y`` in ``x``'s shape (``y`` itself where it has it already)."""
    return y if y.shape == x.shape else y.view_as(x)


class NodeBatchNorm(torch.nn.BatchNorm1d):
    """BatchNorm over the channel (last) dim of ``[..., N, C]``: statistics over all nodes of all
    graphs; optionally a residual added and a ReLU after it, fused with the normalisation on the
    CPU (``sphgnn.backend.batch_norm``)."""

    def forward(self, x: Tensor, residual: Tensor | None = None, relu: bool = False) -> Tensor:
        """``ReLU(BN(x) + residual)`` per channel (the add and the ReLU where asked):
        ``[..., N, C]`` -> the same shape."""
        flat = _rows(x)
        res = None if residual is None else _rows(residual)
        batch_stats = self.training or self.running_mean is None
        if batch_stats and self._fused(flat):
            return _like(self._fused_forward(flat, res, relu), x)
        out = self._native(flat)
        if res is not None:
            out = out + res
        return _like(torch.relu(out) if relu else out, x)

    def _fused(self, flat: Tensor) -> bool:
        mode = backend.batch_norm
        if mode == "native" or is_exporting():
            return False
        if flat.size(0) < 2 or flat.dtype not in (torch.float32, torch.bfloat16):
            return False  # native's own error for one row; other dtypes natively
        if mode == "fused":
            return True
        widest = backend.batch_norm_max_channels
        if kernels.available(flat) is not None:
            widest = backend.kernel_batch_norm_max_channels
        return flat.device.type == "cpu" and flat.size(1) < widest

    def _fused_forward(self, flat: Tensor, residual: Tensor | None, relu: bool) -> Tensor:
        """:func:`~sphgnn.nn.functional.batch_norm_act`, which updates the running statistics as
        ``BatchNorm1d`` updates them (not during a checkpoint's recomputation)."""
        update = self.track_running_stats and self.running_mean is not None
        if update and not _recomputing():
            stats = {
                "running_mean": self.running_mean,
                "running_var": self.running_var,
                "num_batches_tracked": self.num_batches_tracked,
                "momentum": self.momentum,
            }
        else:
            stats = {}
        out, _, _ = batch_norm_act(flat, self.weight, self.bias, self.eps, residual, relu, **stats)
        return out

    def _native(self, flat: Tensor) -> Tensor:
        """``BatchNorm1d`` itself (a checkpoint's recomputation leaves the running statistics as
        the first pass left them)."""
        if not (self.training and self.track_running_stats and _recomputing()):
            return super().forward(flat)
        # the same kernel as the first pass (checkpointing compares what it saves),
        # then undo its update
        saved = [t.clone() for t in (self.running_mean, self.running_var, self.num_batches_tracked)]
        out = super().forward(flat)
        with torch.no_grad():
            for buffer, value in zip(
                (self.running_mean, self.running_var, self.num_batches_tracked), saved
            ):
                buffer.copy_(value)
        return out


class ConvBNReLU(torch.nn.Module):
    r"""One mesh convolution, BatchNorm over all nodes, then ReLU: the paper's ``dconv`` and the
    layers of ``convb`` (whose last adds the block's residual :math:`\mathbf{r}` before the ReLU).

    .. math::
        \mathbf{y} = \mathrm{ReLU}(\mathrm{BN}(\mathrm{conv}(\mathbf{x})) + \mathbf{r})

    Args:
        in_channels: input features per node.
        out_channels: output features per node.
        kernel: a name of :data:`KERNELS` (``"mesh"``, ``"oriented"``, ``"subdivnet"``); the conv
            has no bias (BatchNorm follows).
        relu: apply the ReLU.

    Shapes:
        - **input:** ``x`` :math:`(*, N, C_{in})` and the graph as the convolutions take it
          (``edge_index``, ``edge_type`` [, ``orientation``]; or ``nbr`` / ``stencil``);
          ``residual`` :math:`(*, N, C_{out})` or ``None``.
        - **output:** :math:`(*, N, C_{out})`.
    """

    def __init__(
        self, in_channels: int, out_channels: int, kernel: str = "mesh", relu: bool = True
    ):
        super().__init__()
        self.conv = conv_class(kernel)(in_channels, out_channels, bias=False)
        self.bn = NodeBatchNorm(out_channels)
        self.relu = relu

    def reset_parameters(self) -> None:
        """Reinitialise the conv's weights and the BatchNorm's affine weights and statistics."""
        self.conv.reset_parameters()
        self.bn.reset_parameters()

    def forward(
        self,
        x: Tensor,
        edge_index: Tensor | None = None,
        edge_type: Tensor | None = None,
        nbr: Tensor | None = None,
        stencil: Stencil | LayoutStencil | Tensor | None = None,
        orientation: Tensor | None = None,
        residual: Tensor | None = None,
    ) -> Tensor:
        """Convolve, normalise, add ``residual`` and (with ``relu``) rectify:
        ``[*, N, C_in] -> [*, N, C_out]``."""
        h = self.conv(x, edge_index, edge_type, nbr=nbr, stencil=stencil, orientation=orientation)
        return self.bn(h, residual, self.relu)


class MeshConvBlock(torch.nn.Module):
    r"""The encoder's ``convb``: three conv layers with a residual from the first to the last.

    .. math::
        \mathbf{h}_1 = \mathrm{ReLU}(\mathrm{BN}(\mathrm{conv}_1(\mathbf{x}))),\;
        \mathbf{h}_2 = \mathrm{ReLU}(\mathrm{BN}(\mathrm{conv}_2(\mathbf{h}_1))),\;
        \mathbf{y} = \mathrm{ReLU}(\mathrm{BN}(\mathrm{conv}_3(\mathbf{h}_2)) + \mathbf{h}_1)

    Args:
        in_channels: input features per node.
        out_channels: output features of all three layers.
        kernel: a name of :data:`KERNELS`.

    Shapes:
        - **input:** ``x`` :math:`(*, F, C_{in})` and the graph as :class:`ConvBNReLU` takes it.
        - **output:** :math:`(*, F, C_{out})`.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel: str = "mesh"):
        super().__init__()
        self.conv1 = ConvBNReLU(in_channels, out_channels, kernel)
        self.conv2 = ConvBNReLU(out_channels, out_channels, kernel)
        self.conv3 = ConvBNReLU(out_channels, out_channels, kernel)  # after the residual

    def reset_parameters(self) -> None:
        """Reinitialise the three layers (:meth:`ConvBNReLU.reset_parameters`)."""
        for layer in (self.conv1, self.conv2, self.conv3):
            layer.reset_parameters()

    def forward(
        self,
        x: Tensor,
        edge_index: Tensor | None = None,
        edge_type: Tensor | None = None,
        nbr: Tensor | None = None,
        stencil: Stencil | LayoutStencil | Tensor | None = None,
        orientation: Tensor | None = None,
    ) -> Tensor:
        """Apply the three layers and the residual: ``[*, F, C_in] -> [*, F, C_out]``."""
        if stencil is None and nbr is not None:  # once for the three layers
            oriented = self.conv1.conv.num_orientations > 1
            stencil = build_stencil(nbr, orientation if oriented else None)
        graph = (edge_index, edge_type, None, stencil, orientation)
        h1 = self.conv1(x, *graph)
        return self.conv3(self.conv2(h1, *graph), *graph, residual=h1)


__all__ = [
    "KERNELS",
    "ConvBNReLU",
    "MeshConvBlock",
    "NodeBatchNorm",
    "conv_class",
    "recomputation",
]
