"""SphereDepth beside the ResNet-50 encoder-decoder of HoHoNet / BiFuse."""

from __future__ import annotations

import statistics

import torch

from sphgnn.runtime import build_model, example_input
from studies.profiling import (
    sgemm_gflops,
)

from .common import count_flops, model_config, ms, once


def section_peers(repeat: int) -> list[str]:
    """SphereDepth beside the ResNet-50 encoder-decoder of HoHoNet / BiFuse, in one process."""
    from studies.peers import ResNet50EncoderDecoder, encoder_parameters

    peak = sgemm_gflops()
    torch.manual_seed(0)
    peer = ResNet50EncoderDecoder().eval()
    source = " (torchvision)" if peer.torchvision else ""
    pano = torch.randn(1, 3, 512, 1024)
    models = {
        f"ResNet-50 encoder-decoder{source}, 512x1024": (peer, pano),
        f"its ResNet-50 encoder alone{source}, 512x1024": (peer.encode, pano),
    }
    for mr in (6, 5):
        config = model_config(mr, 2, 1.0)
        models[f"SphereDepth {{{mr},2}}, width 1.0, {config.data.height}x{config.data.width}"] = (
            build_model(config).eval(),
            example_input(config, 1),
        )
    flops, times = {}, {name: [] for name in models}
    with torch.no_grad():
        for name, (model, x) in models.items():
            flops[name] = count_flops(lambda model=model, x=x: model(x))
            model(x)  # warm-up
        for _ in range(max(3, repeat // 2)):  # interleaved, so drift hits every model alike
            for name, (model, x) in models.items():
                times[name].append(once(lambda model=model, x=x: model(x)))
    reference = statistics.median(next(iter(times.values())))
    lines = [
        "## Beside the peers' backbone",
        "",
        "Forward pass, batch 1, fp32, eval, no grad, random weights, one process, the models "
        f"interleaved ({max(3, repeat // 2)} rounds, median). The peer is the ResNet-50 "
        "encoder (the backbone of HoHoNet and BiFuse; torchvision's when installed, else the same "
        "network, `scripts/studies/peers.py`) with a plain UNet decoder to full resolution. FLOPs: "
        "every convolution and matrix product (`torch.utils.flop_counter`). sgemm: "
        f"{peak:.0f} GFLOP/s.",
        "",
        "| model | parameters | GFLOP | forward (ms) | GFLOP/s | time vs the encoder-decoder |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, (model, _) in models.items():
        t = statistics.median(times[name])
        if model == peer.encode:
            params = encoder_parameters(peer)
        else:
            params = sum(p.numel() for p in model.parameters())
        lines.append(
            f"| {name} | {params:,} | {flops[name] / 1e9:.1f} | {ms(t)} "
            f"| {flops[name] / t / 1e9:.0f} | {t / reference:.2f}x |"
        )
    lines.append("")
    return lines
