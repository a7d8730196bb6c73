"""The equirectangular baseline: a plain 2-D convolution UNet with SphereDepth's stages and
channels."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from .sphere_depth import SKIP_STAGES, unet_plan

PADDINGS = ("zeros", "circular")


class PanoramaConv2d(torch.nn.Conv2d):
    """``Conv2d`` with "same" padding: zeros, or ``"circular"``: longitude wraps around the seam
    (the columns are periodic), latitude is zero-padded."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        bias: bool = True,
        padding: str = "zeros",
    ):
        if padding not in PADDINGS:
            raise ValueError(f"padding must be one of {PADDINGS}, got {padding!r}")
        super().__init__(in_channels, out_channels, kernel_size, padding=0, bias=bias)
        self.wrap = padding == "circular"

    def forward(self, x: Tensor) -> Tensor:
        """Pad ``x`` ``[B, C, H, W]`` as set by ``padding`` and convolve: same ``H`` and ``W``."""
        p = self.kernel_size[0] // 2
        if self.wrap:
            x = F.pad(F.pad(x, (p, p, 0, 0), mode="circular"), (0, 0, p, p))
        else:
            x = F.pad(x, (p, p, p, p))
        return super().forward(x)


class Conv2dBNReLU(torch.nn.Module):
    """``relu(bn(conv(x)))`` on the image (``relu`` optional)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        relu: bool = True,
        padding: str = "zeros",
    ):
        super().__init__()
        self.conv = PanoramaConv2d(
            in_channels, out_channels, kernel_size, bias=False, padding=padding
        )
        self.bn = torch.nn.BatchNorm2d(out_channels)
        self.relu = relu

    def forward(self, x: Tensor) -> Tensor:
        x = self.bn(self.conv(x))
        return torch.relu(x) if self.relu else x


class Conv2dBlock(torch.nn.Module):
    """Three conv layers with a residual from the first to the last (the 2-D twin of
    ``MeshConvBlock``)."""

    def __init__(
        self, in_channels: int, out_channels: int, kernel_size: int = 3, padding: str = "zeros"
    ):
        super().__init__()
        self.conv1 = Conv2dBNReLU(in_channels, out_channels, kernel_size, padding=padding)
        self.conv2 = Conv2dBNReLU(out_channels, out_channels, kernel_size, padding=padding)
        self.conv3 = Conv2dBNReLU(
            out_channels, out_channels, kernel_size, relu=False, padding=padding
        )

    def forward(self, x: Tensor) -> Tensor:
        h1 = self.conv1(x)
        return torch.relu(self.conv3(self.conv2(h1)) + h1)


class EquirectUNet(torch.nn.Module):
    r"""A plain UNet on the equirectangular image: the stages, blocks, skips and heads of
    :class:`~sphgnn.models.SphereDepthUNet` with 2-D convolutions, 2x2 max pooling (4 pixels -> 1,
    like 4 faces -> 1) and nearest 2x upsampling.

    A 3x3 kernel has 9 taps where the mesh kernel has 4, so ``width = 2/3`` of the sphere model's
    width gives about the same number of parameters.

    Args:
        in_channels: image channels.
        width: multiplies every channel count of :func:`~sphgnn.models.sphere_depth.unet_plan`.
        num_pools: encoder depth.
        kernel_size: square kernel of every convolution.
        depth_floor: added to the softplus of the heads (metres), so outputs stay positive.
        padding: ``"zeros"`` (the seam and the poles are what it does not know about) or
            ``"circular"`` (longitude wraps: the usual seam fix).
        pack: ``pixel_unshuffle`` factor ``p``: the network runs on ``p x p`` blocks of pixels
            carried as channels and each head predicts ``p * p`` depths per position (the 2-D twin
            of SphereDepth's triangle resolution: ``p = 2**TR``).
        encoder_only: build the encoder alone (no decoder, no heads): a branch of another model,
            driven by :meth:`encode_stage` (:class:`~sphgnn.models.FusionUNet`).

    Shapes:
        - **input:** ``x`` :math:`(B, C, H, W)` with ``H`` and ``W`` divisible by
          ``pack * 2**num_pools``.
        - **output:** list of :math:`(B, 1, H / 2^s, W / 2^s)` for the stages with a head, finest
          first.
    """

    def __init__(
        self,
        in_channels: int = 3,
        width: float = 1.0,
        num_pools: int = 5,
        kernel_size: int = 3,
        depth_floor: float = 1e-3,
        padding: str = "zeros",
        pack: int = 1,
        encoder_only: bool = False,
    ):
        super().__init__()
        if isinstance(pack, bool) or not isinstance(pack, int) or pack < 1:
            raise ValueError(f"pack must be a positive integer, got {pack!r}")
        encoder, decoder = unet_plan(in_channels * pack**2, width, num_pools)
        self.in_channels, self.width, self.num_pools, self.depth_floor = (
            in_channels,
            width,
            num_pools,
            depth_floor,
        )
        self.padding, self.pack = padding, pack
        self.stage_channels = [blocks[-1][1] for blocks in encoder]
        """Output channels of each encoder stage, stage 0 first."""
        self.encoder = torch.nn.ModuleList(
            torch.nn.ModuleList(
                Conv2dBlock(c_in, c_out, kernel_size, padding) for c_in, c_out in blocks
            )
            for blocks in encoder
        )
        self.decoder = torch.nn.ModuleDict()
        self.heads = torch.nn.ModuleDict()
        for stage, c_in, c_out, head in [] if encoder_only else decoder:
            self.decoder[str(stage)] = Conv2dBNReLU(c_in, c_out, kernel_size, padding=padding)
            if head:
                self.heads[str(stage)] = PanoramaConv2d(
                    c_out, pack**2, kernel_size, padding=padding
                )

    @property
    def output_stages(self) -> list[int]:
        """Stages with a depth head, finest first (output ``s`` is at ``1 / 2**s`` of the input
        size)."""
        return sorted(int(s) for s in self.heads)

    def forward(self, x: Tensor) -> list[Tensor]:
        """Depth maps ``[B, 1, H / 2**s, W / 2**s]`` of :attr:`output_stages`, finest first."""
        step = self.pack * 2**self.num_pools
        if x.dim() != 4 or x.size(1) != self.in_channels or x.size(2) % step or x.size(3) % step:
            raise ValueError(
                f"x must have shape [B, {self.in_channels}, H, W] with H and W divisible by "
                f"{step}, got {list(x.shape)}"
            )
        h = F.pixel_unshuffle(x, self.pack) if self.pack > 1 else x
        skips = []
        for stage in range(len(self.encoder)):
            h = self.encode_stage(h, stage)
            skips.append(h)
        return self.decode(skips)

    def encode_stage(self, h: Tensor, stage: int) -> Tensor:
        """Encoder stage ``stage``: 2x2 max pooling (unless the first), then its blocks."""
        if stage:
            h = F.max_pool2d(h, 2)
        for block in self.encoder[stage]:
            h = block(h)
        return h

    def decode(self, skips: list[Tensor]) -> list[Tensor]:
        """The decoder from the encoder stages' outputs (stage 0 first): the depth maps of
        :attr:`output_stages`, finest first."""
        if not self.decoder:
            raise RuntimeError("this EquirectUNet was built with encoder_only=True")
        h, outputs = skips[-1], []
        for stage in reversed(range(self.num_pools)):
            h = F.interpolate(h, scale_factor=2, mode="nearest")
            if stage < SKIP_STAGES:
                h = torch.cat([h, skips[stage]], dim=1)
            h = self.decoder[str(stage)](h)
            if str(stage) in self.heads:
                depth = self.heads[str(stage)](h)
                depth = F.pixel_shuffle(depth, self.pack) if self.pack > 1 else depth
                outputs.append(F.softplus(depth) + self.depth_floor)
        return outputs[::-1]

    def extra_repr(self) -> str:
        """Describe the width, depth, padding and packing in the module's repr."""
        return (
            f"width={self.width}, num_pools={self.num_pools}, padding={self.padding!r}, "
            f"pack={self.pack}" + (", encoder_only=True" if not self.decoder else "")
        )


__all__ = ["PADDINGS", "EquirectUNet", "PanoramaConv2d"]
