"""SphereDepth's UNet on the icosphere (supplementary, "Network Structure")."""

from __future__ import annotations

from contextlib import nullcontext

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.checkpoint import checkpoint as activation_checkpoint

from .. import mesh
from .._checks import check_level
from ..graph import sphere_graph
from ..nn import (
    ConvBNReLU,
    GroupedLayout,
    LayoutStencil,
    MeshConvBlock,
    MeshPool,
    MeshUnpool,
)
from ..nn.blocks import conv_class, recomputation

ENCODER_CHANNELS: tuple[tuple[int, ...], ...] = (
    (64, 64),  # convb_00, convb_01
    (64, 128),  # convb_10, convb_11
    (128, 128, 256),  # convb_20 .. convb_22
    (256, 256, 512),  # convb_30 .. convb_32
    (512, 512, 512),  # convb_40 .. convb_42
    (512, 512, 512),  # convb_50 .. convb_52
)
"""Output channels of the ``convb`` blocks of each encoder stage (stage ``s`` at level
``MR - s``)."""

DECODER_CHANNELS: tuple[int, ...] = (32, 64, 128, 256, 512)
"""Output channels of ``dconv_s`` for decoder stages ``s = 0 .. 4``."""

SKIP_STAGES = 4
"""Decoder stages 0..3 concatenate the encoder's features of their level; ``dconv_4`` has no
skip."""

HEAD_STAGES = 4
"""Depth heads ``output_0 .. output_3``."""


def head_stages(num_pools: int) -> list[int]:
    """The stages with a depth head in a UNet of ``num_pools`` pools, finest first (the
    ``output_stages`` of every model here, known without building one)."""
    return [stage for stage in range(num_pools) if stage < HEAD_STAGES]


def unet_plan(
    in_channels: int, width: float, num_pools: int
) -> tuple[list[list[tuple[int, int]]], list[tuple[int, int, int, bool]]]:
    """The supplementary table's channels for ``num_pools`` pools, every count scaled by ``width``.

    Returns the encoder stages as lists of ``(c_in, c_out)`` per block, and the decoder stages,
    deepest first, as ``(stage, c_in, c_out, has_head)`` (``c_in`` includes the skip).
    """
    if not 1 <= num_pools <= len(DECODER_CHANNELS):
        raise ValueError(f"num_pools must be in 1..{len(DECODER_CHANNELS)}, got {num_pools}")

    def ch(c: int) -> int:
        return max(1, int(round(c * width)))

    encoder, c_in = [], in_channels
    for stage in range(num_pools + 1):
        blocks = []
        for c_out in ENCODER_CHANNELS[stage]:
            blocks.append((c_in, ch(c_out)))
            c_in = ch(c_out)
        encoder.append(blocks)
    decoder = []
    for stage in reversed(range(num_pools)):
        skip = ch(ENCODER_CHANNELS[stage][-1]) if stage < SKIP_STAGES else 0
        head = stage in head_stages(num_pools)
        decoder.append((stage, c_in + skip, ch(DECODER_CHANNELS[stage]), head))
        c_in = ch(DECODER_CHANNELS[stage])
    return encoder, decoder


def _recomputation():
    """Activation checkpointing's contexts: none for the first pass, :func:`recomputation` for
    the second (BatchNorm then leaves its running statistics alone)."""
    return nullcontext(), recomputation()


class SphereDepthUNet(torch.nn.Module):
    r"""The SphereDepth network: a UNet of mesh convolutions over the icosphere hierarchy.

    Layer by layer the supplementary table, with ``num_pools = 5``: encoder stages
    ``convb_s0 .. convb_s2`` (:data:`ENCODER_CHANNELS`) separated by ``pool_0 .. pool_4``; decoder
    ``unpool_s`` then ``dconv_s`` (:data:`DECODER_CHANNELS`) for ``s = 4 .. 0``, where stages 0..3
    concatenate the output of the last encoder block of their level (``convb_32``, ``convb_22``,
    ``convb_11``, ``convb_01``: the only choice consistent with the table's channel counts, whose
    skip names ``convb_31`` / ``convb_21`` disagree with them); and heads ``output_3 .. output_0``
    (a mesh conv to ``4**TR`` values, then ``softplus + depth_floor``, so depths are positive).

    Args:
        mr: mesh resolution (input level).
        tr: triangle resolution: each face carries ``4**tr`` samples
            (:func:`sphgnn.sampling.pack_subfaces`).
        in_channels: channels per sample (3 for RGB).
        width: multiplies every channel count (1.0 is the paper; e.g. 0.25 for CPU-sized models).
        num_pools: encoder depth, at most ``mr``. Fewer pools drop the deepest stages (and the heads
            of stages that no longer exist): the way to run small ``mr``.
        kernel: ``"mesh"`` (SphereDepth's, one weight set), ``"oriented"`` (one weight set per
            orientation class, :class:`~sphgnn.nn.OrientedMeshConv`) or ``"subdivnet"``
            (rotation-invariant, Table 3).
        labelling: slot labelling of the neighbourhoods and of the packed sub-faces,
            ``"canonical"``, ``"native"`` or ``"north"`` (see :mod:`sphgnn.mesh`).
        activation_checkpointing: recompute each block in the backward pass to save memory;
            results, gradients and BatchNorm running statistics are those without it.
        depth_floor: added to the softplus of the heads (metres), so outputs stay positive.
        unpool: ``"copy"`` (the paper) or ``"smooth"`` (:class:`sphgnn.nn.MeshUnpool`).
        encoder_only: build the encoder alone (no decoder, no heads): a branch of another model,
            driven by :meth:`encode_stage` (:class:`~sphgnn.models.FusionUNet`).

    Shapes:
        - **input:** ``x`` :math:`(B, 20 \cdot 4^{MR}, C \cdot 4^{TR})`.
        - **output:** list of :math:`(B, 20 \cdot 4^{MR - s}, 4^{TR})` for the stages ``s`` with a
          head, finest first.
    """

    def __init__(
        self,
        mr: int,
        tr: int,
        in_channels: int = 3,
        width: float = 1.0,
        num_pools: int = 5,
        kernel: str = "mesh",
        labelling: str = mesh.DEFAULT_LABELLING,
        activation_checkpointing: bool = False,
        depth_floor: float = 1e-3,
        unpool: str = "copy",
        encoder_only: bool = False,
    ):
        super().__init__()
        self.mr = check_level(mr, "mr")
        self.tr = check_level(tr, "tr", max_level=mesh.MAX_LEVEL - self.mr)
        encoder, decoder = unet_plan(in_channels * 4**tr, width, num_pools)
        if num_pools > mr:
            raise ValueError(
                f"num_pools={num_pools} exceeds mr={mr}: every pool halves the level, so at most "
                f"mr pools fit; pass num_pools={max(1, mr)} (fewer stages) or a larger mr"
            )
        if in_channels <= 0 or width <= 0:
            raise ValueError(f"in_channels and width must be positive, got {in_channels}, {width}")
        oriented = conv_class(kernel).num_orientations > 1  # also validates the name
        mesh.check_labelling(labelling)
        self.in_channels, self.width, self.num_pools = in_channels, width, num_pools
        self.kernel, self.labelling = kernel, labelling
        self.activation_checkpointing = activation_checkpointing
        self.depth_floor, self.unpool_mode = depth_floor, unpool
        self.stage_channels = [blocks[-1][1] for blocks in encoder]
        """Output channels of each encoder stage, stage 0 first."""

        self.encoder = torch.nn.ModuleList(
            torch.nn.ModuleList(MeshConvBlock(c_in, c_out, kernel) for c_in, c_out in blocks)
            for blocks in encoder
        )
        self.pool = MeshPool("max")
        self.unpool = torch.nn.ModuleDict(
            {
                str(s): MeshUnpool(unpool, mr - s - 1 if unpool == "smooth" else None)
                for s in range(0 if encoder_only else num_pools)
            }
        )
        self.decoder = torch.nn.ModuleDict()
        self.heads = torch.nn.ModuleDict()
        for stage, c_in, c_out, head in [] if encoder_only else decoder:
            self.decoder[str(stage)] = ConvBNReLU(c_in, c_out, kernel)
            if head:
                self.heads[str(stage)] = conv_class(kernel)(c_out, 4**tr)

        # topology, built once, never saved or copied: each level's features stay grouped by
        # orientation class from layer to layer (one batched product per layer, no reordering)
        levels = range(mr - num_pools, mr + 1)
        graphs = {level: sphere_graph(level, labelling) for level in levels}
        self.layouts = torch.nn.ModuleDict(
            {
                str(level): GroupedLayout(
                    graphs[level].nbr,
                    graphs[level].orientation if oriented else None,
                    graphs[level - 1].orientation if oriented and level > levels[0] else None,
                    with_parent=level > levels[0],
                )
                for level in levels
            }
        )

    @property
    def output_stages(self) -> list[int]:
        """Stages with a depth head, finest first (output ``s`` is at level ``mr - s``)."""
        return sorted(int(s) for s in self.heads)

    def layout(self, level: int) -> GroupedLayout:
        """The :class:`~sphgnn.nn.GroupedLayout` of ``level`` (its buffers follow ``.to``)."""
        return self.layouts[str(level)]

    def _run(self, block: torch.nn.Module, x: Tensor, stencil: LayoutStencil) -> Tensor:
        if self.activation_checkpointing and self.training and torch.is_grad_enabled():
            # compiled, the compiler recomputes: no recomputation context (nor one it could trace)
            context = {} if torch.compiler.is_compiling() else {"context_fn": _recomputation}
            return activation_checkpoint(block, x, stencil=stencil, use_reentrant=False, **context)
        return block(x, stencil=stencil)

    def forward(self, x: Tensor) -> list[Tensor]:
        """Depths ``[B, 20 * 4**(mr - s), 4**tr]`` of :attr:`output_stages`, finest first."""
        expect = (mesh.num_faces(self.mr), self.in_channels * 4**self.tr)
        if x.dim() != 3 or tuple(x.shape[1:]) != expect:
            raise ValueError(
                f"x must have shape [B, 20*4^mr, in_channels*4^tr] = [B, {expect[0]}, {expect[1]}] "
                f"(mr={self.mr}, tr={self.tr}, in_channels={self.in_channels}), got {list(x.shape)}"
            )
        batch = x.size(0)
        h = self.layout(self.mr).pack(x)  # rows [B N, C] of each level's layout from here on
        skips = []
        for stage in range(len(self.encoder)):
            h = self.encode_stage(h, stage, batch)
            skips.append(h)
        return self.decode(skips, batch)

    def encode_stage(self, h: Tensor, stage: int, batch: int) -> Tensor:
        """Encoder stage ``stage`` (pool, unless the first, then its blocks) on the layout rows
        ``[B N, C]`` of level ``mr - stage + 1`` (``mr`` for stage 0)."""
        level = self.mr - stage
        if stage:
            h = self.pool(self.layout(level + 1).gather_children(h, batch))
        stencil = self.layout(level).stencil(batch)
        for block in self.encoder[stage]:
            h = self._run(block, h, stencil)
        return h

    def decode(self, skips: list[Tensor], batch: int) -> list[Tensor]:
        """The decoder from the encoder stages' outputs (layout rows, stage 0 first): the depths
        of :attr:`output_stages`, finest first."""
        if not self.decoder:
            raise RuntimeError("this SphereDepthUNet was built with encoder_only=True")
        h, outputs = skips[-1], []
        for stage in reversed(range(self.num_pools)):
            level, layout = self.mr - stage, self.layout(self.mr - stage)
            unpool = self.unpool[str(stage)]
            if unpool.mode == "copy":
                h = layout.gather_parents(h, batch)
            else:  # the smooth stencil is in node order
                h = layout.pack(unpool(self.layout(level - 1).unpack(h, batch)))
            if stage < SKIP_STAGES:
                h = torch.cat([h, skips[stage]], dim=-1)
            stencil = layout.stencil(batch)
            h = self._run(self.decoder[str(stage)], h, stencil)
            if str(stage) in self.heads:
                depth = layout.unpack(self.heads[str(stage)](h, stencil=stencil), batch)
                outputs.append(F.softplus(depth) + self.depth_floor)
        return outputs[::-1]

    def extra_repr(self) -> str:
        """Describe the resolutions, width, depth, kernel, labelling and unpooling in the repr."""
        return (
            f"mr={self.mr}, tr={self.tr}, in_channels={self.in_channels}, width={self.width}, "
            f"num_pools={self.num_pools}, kernel={self.kernel!r}, labelling={self.labelling!r}, "
            f"unpool={self.unpool_mode!r}" + (", encoder_only=True" if not self.decoder else "")
        )


__all__ = [
    "DECODER_CHANNELS",
    "ENCODER_CHANNELS",
    "SphereDepthUNet",
    "head_stages",
    "unet_plan",
]
