"""The peers' backbone for speed comparisons: a ResNet-50 encoder-decoder (random weights).

HoHoNet and BiFuse encode the equirectangular panorama with a ResNet-50; this is that encoder
(torchvision's ``resnet50`` when torchvision is installed, else the same network defined here: the
bottleneck ResNet-50 v1.5, 23,508,032 parameters without the classifier) with a plain UNet decoder
back to full resolution (bilinear upsampling, skip concatenation, one 3x3 conv + BN + ReLU per
stage with 256, 128, 64, 32, 16 channels, one depth channel). Used by ``scripts/benchmark.py`` only.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

RESNET50_BLOCKS = (3, 4, 6, 3)
RESNET50_PARAMETERS = 23_508_032  # torchvision's resnet50 without its fc layer
DECODER_CHANNELS = (256, 128, 64, 32, 16)


def conv_bn(c_in: int, c_out: int, kernel: int, stride: int = 1, relu: bool = True) -> nn.Module:
    """Conv (no bias), BatchNorm and optionally ReLU."""
    layers = [
        nn.Conv2d(c_in, c_out, kernel, stride, kernel // 2, bias=False),
        nn.BatchNorm2d(c_out),
    ]
    return nn.Sequential(*layers, *([nn.ReLU(inplace=True)] if relu else []))


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (carrying the stride, as v1.5), 1x1 expand by 4, plus the shortcut."""

    def __init__(self, c_in: int, width: int, stride: int):
        super().__init__()
        self.body = nn.Sequential(
            conv_bn(c_in, width, 1),
            conv_bn(width, width, 3, stride),
            conv_bn(width, 4 * width, 1, relu=False),
        )
        self.shortcut = (
            conv_bn(c_in, 4 * width, 1, stride, relu=False)
            if stride != 1 or c_in != 4 * width
            else nn.Identity()
        )

    def forward(self, x: Tensor) -> Tensor:
        """``[B, c_in, H, W] -> [B, 4 width, H / stride, W / stride]``."""
        return torch.relu(self.body(x) + self.shortcut(x))


def resnet50_stages() -> tuple[nn.Module, nn.Module, list[nn.Module], bool]:
    """The stem (to 1/2), its max pool (to 1/4) and the four stages of a ResNet-50, and whether
    torchvision provided them."""
    try:
        from torchvision.models import resnet50
    except Exception:  # not installed, or built for another torch
        stages, c_in = [], 64
        for i, count in enumerate(RESNET50_BLOCKS):
            width = 64 * 2**i
            blocks = [Bottleneck(c_in, width, 2 if i else 1)]
            blocks += [Bottleneck(4 * width, width, 1) for _ in range(count - 1)]
            stages.append(nn.Sequential(*blocks))
            c_in = 4 * width
        return conv_bn(3, 64, 7, 2), nn.MaxPool2d(3, 2, 1), stages, False
    net = resnet50(weights=None)
    stem = nn.Sequential(net.conv1, net.bn1, net.relu)
    return stem, net.maxpool, [net.layer1, net.layer2, net.layer3, net.layer4], True


class ResNet50EncoderDecoder(nn.Module):
    """Panorama ``[B, 3, H, W]`` -> depth ``[B, 1, H, W]`` (H, W divisible by 32)."""

    def __init__(self):
        super().__init__()
        self.stem, self.pool, stages, self.torchvision = resnet50_stages()
        self.stages = nn.ModuleList(stages)
        skips = (1024, 512, 256, 64, 0)  # layer3 (1/16), layer2, layer1, the stem (1/2), none
        c_in, decoder = 2048, []
        for c_out, skip in zip(DECODER_CHANNELS, skips):
            decoder.append(conv_bn(c_in + skip, c_out, 3))
            c_in = c_out
        self.decoder = nn.ModuleList(decoder)
        self.head = nn.Conv2d(c_in, 1, 3, padding=1)

    def encode(self, x: Tensor) -> list[Tensor]:
        """The stem's (1/2) and the four stages' (1/4 .. 1/32) features."""
        h = self.stem(x)
        features = [h]
        h = self.pool(h)
        for stage in self.stages:
            h = stage(h)
            features.append(h)
        return features

    def forward(self, x: Tensor) -> Tensor:
        """Encode to 1/32, then decode with the skips of 1/16 .. 1/2, and to 1/1."""
        features = self.encode(x)
        h = features[-1]
        skips = features[-2::-1]  # layer3 (1/16), layer2, layer1, the stem (1/2)
        for i, layer in enumerate(self.decoder):
            size = skips[i].shape[-2:] if i < len(skips) else x.shape[-2:]
            h = F.interpolate(h, size=size, mode="bilinear", align_corners=False)
            h = layer(torch.cat([h, skips[i]], 1) if i < len(skips) else h)
        return self.head(h)


def encoder_parameters(model: ResNet50EncoderDecoder) -> int:
    """Parameters of the ResNet-50 part (stem and stages)."""
    return sum(p.numel() for m in (model.stem, model.stages) for p in m.parameters())


__all__ = [
    "RESNET50_PARAMETERS",
    "ResNet50EncoderDecoder",
    "encoder_parameters",
    "resnet50_stages",
]
