"""The equirectangular baseline: a plain 2-D convolution UNet with SphereDepth's stages and channels."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from .sphere_depth import SKIP_STAGES, unet_plan


class Conv2dBNReLU(torch.nn.Module):
    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, relu: bool = True):
        super().__init__()
        self.conv = torch.nn.Conv2d(in_channels, out_channels, kernel_size, padding=kernel_size // 2, bias=False)
        self.bn = torch.nn.BatchNorm2d(out_channels)
        self.relu = relu

    def forward(self, x: Tensor) -> Tensor:
        x = self.bn(self.conv(x))
        return torch.relu(x) if self.relu else x


class Conv2dBlock(torch.nn.Module):
    """Three conv layers with a residual from the first to the last (the 2-D twin of ``MeshConvBlock``)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3):
        super().__init__()
        self.conv1 = Conv2dBNReLU(in_channels, out_channels, kernel_size)
        self.conv2 = Conv2dBNReLU(out_channels, out_channels, kernel_size)
        self.conv3 = Conv2dBNReLU(out_channels, out_channels, kernel_size, relu=False)

    def forward(self, x: Tensor) -> Tensor:
        h1 = self.conv1(x)
        return torch.relu(self.conv3(self.conv2(h1)) + h1)


class EquirectUNet(torch.nn.Module):
    r"""A plain UNet on the equirectangular image: the stages, blocks, skips and heads of
    :class:`~sphgnn.models.SphereDepthUNet` with 2-D convolutions (zero padding: the seam and the
    poles are what it does not know about), 2x2 max pooling (4 pixels -> 1, like 4 faces -> 1) and
    nearest 2x upsampling.

    A 3x3 kernel has 9 taps where the mesh kernel has 4, so ``width = 2/3`` of the sphere model's
    width gives about the same number of parameters.

    Shapes:
        - **input:** ``x`` :math:`(B, C, H, W)` with ``H`` and ``W`` divisible by ``2**num_pools``.
        - **output:** list of :math:`(B, 1, H / 2^s, W / 2^s)` for the stages with a head, finest first.
    """

    def __init__(self, in_channels: int = 3, width: float = 1.0, num_pools: int = 5, kernel_size: int = 3,
                 min_depth: float = 1e-3):
        super().__init__()
        encoder, decoder = unet_plan(in_channels, width, num_pools)
        self.in_channels, self.width, self.num_pools, self.min_depth = in_channels, width, num_pools, min_depth
        self.encoder = torch.nn.ModuleList(
            torch.nn.ModuleList(Conv2dBlock(c_in, c_out, kernel_size) for c_in, c_out in blocks) for blocks in encoder
        )
        self.decoder = torch.nn.ModuleDict()
        self.heads = torch.nn.ModuleDict()
        for stage, c_in, c_out, head in decoder:
            self.decoder[str(stage)] = Conv2dBNReLU(c_in, c_out, kernel_size)
            if head:
                self.heads[str(stage)] = torch.nn.Conv2d(c_out, 1, kernel_size, padding=kernel_size // 2)

    @property
    def output_stages(self) -> list[int]:
        return sorted(int(s) for s in self.heads)

    def forward(self, x: Tensor) -> list[Tensor]:
        step = 2**self.num_pools
        if x.dim() != 4 or x.size(1) != self.in_channels or x.size(2) % step or x.size(3) % step:
            raise ValueError(f"x must have shape [B, {self.in_channels}, H, W] with H and W divisible by {step}, "
                             f"got {list(x.shape)}")
        skips, h = [], x
        for stage, blocks in enumerate(self.encoder):
            if stage:
                h = F.max_pool2d(h, 2)
            for block in blocks:
                h = block(h)
            skips.append(h)
        outputs = []
        for stage in reversed(range(self.num_pools)):
            h = F.interpolate(h, scale_factor=2, mode="nearest")
            if stage < SKIP_STAGES:
                h = torch.cat([h, skips[stage]], dim=1)
            h = self.decoder[str(stage)](h)
            if str(stage) in self.heads:
                outputs.append(F.softplus(self.heads[str(stage)](h)) + self.min_depth)
        return outputs[::-1]


__all__ = ["EquirectUNet"]
