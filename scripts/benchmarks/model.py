"""The whole SphereDepthUNet against the machine's sgemm."""

from __future__ import annotations

import torch

from sphgnn.runtime import build_model, example_input
from studies.profiling import (
    profile_in_subprocess,
    sgemm_gflops,
)

from .common import count_flops, model_config, ms

MATMUL_OPS = (
    "aten::mm",
    "aten::bmm",
    "aten::addmm",
    "aten::baddbmm",
    "sphgnn::stencil_linear",  # the fused stencil product: its gather is inside
)


GATHER_OPS = ("aten::index_select",)


def time_shares(model: torch.nn.Module, x: torch.Tensor) -> dict[str, float]:
    """Self CPU time (s) of one no-grad forward by kind: matrix products, gathers, the rest."""
    from torch.profiler import ProfilerActivity, profile

    with torch.no_grad():
        model(x)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            model(x)
    shares = {"matmul": 0.0, "gather": 0.0, "other": 0.0}
    for event in prof.key_averages():
        kind = (
            "matmul"
            if event.key in MATMUL_OPS
            else "gather"
            if event.key in GATHER_OPS
            else "other"
        )
        shares[kind] += event.self_cpu_time_total / 1e6
    return shares


def section_model(repeat: int) -> list[str]:
    """The whole SphereDepthUNet against the machine's sgemm: forward and training step in fresh
    processes, with the allocator as the CLIs set it and as glibc leaves it, and where the time
    of a forward pass goes."""
    peak = sgemm_gflops()
    default = model_config(5, 2, 1.0).model
    params = sum(p.numel() for p in build_model(model_config(5, 2, 1.0)).parameters())
    lines = [
        "## SphereDepthUNet against the machine",
        "",
        f"The default model (`{default.kernel}` kernel, `{default.labelling}` labelling) at width "
        f"1.0 (the paper's channels), TR 2: **{params:,}** parameters. Reference: fp32 sgemm, "
        f"the best of 10 2048^3 `torch.mm` on {torch.get_num_threads()} threads, measured in each "
        f"row's own process just before it (here, at the start: **{peak:.0f} GFLOP/s**; it "
        "varies by run on this shared machine, so each row is put against its own). Forward: eval "
        "mode, no grad, batch `B`. Training step: forward, multi-scale log loss, backward, fused "
        "Adam. GFLOP/s: the matrix-product FLOPs (`torch.utils.flop_counter`) over the measured "
        "time; % is of the row's sgemm rate. Each row "
        "runs in a fresh process, median of "
        f"{max(2, repeat // 3)} calls after one warm-up; *keep*: the allocator as the CLIs set it "
        "(`sphgnn.cli.keep_freed_memory`: freed memory reused, not unmapped), *system*: glibc's "
        "default (`SPHGNN_ALLOCATOR=system`).",
        "",
        "| MR,TR | width | B | forward (ms) | GFLOP/s | % sgemm | train step (ms) | GFLOP/s "
        "| % sgemm | sgemm GFLOP/s | forward, system (ms) | train, system (ms) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for mr in (5, 6):
        for width in (0.25, 1.0):
            for batch in (1, 4):
                config = model_config(mr, 2, width)
                keep = profile_in_subprocess(config, batch=batch, repeat=max(2, repeat // 3))
                system = profile_in_subprocess(
                    config, batch=batch, repeat=max(2, repeat // 3), allocator="system"
                )
                fwd = keep["forward_flops"] / keep["forward"] / 1e9
                train = keep["train_flops"] / keep["train"] / 1e9
                reference = keep["sgemm_gflops"]  # the row's own process, just before
                lines.append(
                    f"| {mr},2 | {width} | {batch} | {ms(keep['forward'])} | {fwd:.0f} "
                    f"| {100 * fwd / reference:.0f}% | {ms(keep['train'])} | {train:.0f} "
                    f"| {100 * train / reference:.0f}% | {reference:.0f} | {ms(system['forward'])} "
                    f"| {ms(system['train'])} |"
                )
    lines += [
        "",
        "Where the time of one forward pass goes (width 1.0, `torch.profiler` self time, this "
        "process): matrix products (`mm`/`bmm`, and the fused stencil product "
        "`sphgnn::stencil_linear`, whose stencil gather is inside it), the other neighbour and "
        "pooling gathers (`index_select`), and everything else (BatchNorm, ReLU, "
        "concatenation, max pooling, softplus); the products' own rate is their FLOPs over "
        "their time, against this process's sgemm.",
        "",
        "| MR,TR | B | products | gathers | other | products' own GFLOP/s | % sgemm |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for mr in (5, 6):
        for batch in (1, 4):
            config = model_config(mr, 2, 1.0)
            model = build_model(config).eval()
            x = example_input(config, batch)
            reference = sgemm_gflops()
            shares = time_shares(model, x)
            total = sum(shares.values())
            with torch.no_grad():
                flops = count_flops(lambda: model(x))
            rate = flops / shares["matmul"] / 1e9
            lines.append(
                f"| {mr},2 | {batch} | {100 * shares['matmul'] / total:.0f}% "
                f"| {100 * shares['gather'] / total:.0f}% | {100 * shares['other'] / total:.0f}% "
                f"| {rate:.0f} | {100 * rate / reference:.0f}% |"
            )
    lines.append("")
    return lines
