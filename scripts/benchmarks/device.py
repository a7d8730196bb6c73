"""Forward and training step on an accelerator."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import torch

from sphgnn.losses import multi_scale_loss
from sphgnn.runtime import Config, build_model, example_input
from studies.profiling import (
    machine_description,
)

from .common import model_config, ms

PAPER_TABLE_4 = {(5, 1): "~60 ms, ~3.8 GB", (5, 2): "~80 ms, ~4.2 GB", (6, 1): "~240 ms, ~14 GB"}
"""The paper's Table 4 (360D, training): time and GPU memory per setting."""


def section_device(
    repeat: int, device: str = "cuda", configs: list[Config] | None = None, batch: int = 4
) -> list[str]:
    """Forward and training step on an accelerator (fp32 and AMP bf16 / fp16), with the peak
    memory, beside the paper's Table 4; run it with ``--device cuda`` on a GPU. ``configs``:
    default {5,1}, {5,2}, {6,1}, {6,2} at width 1.0."""
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("the device section needs a CUDA GPU (--device cuda); none is visible")
    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else machine_description()

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    def timed(fn: Callable[[], object]) -> float:
        fn()
        sync()
        times = []
        for _ in range(max(3, repeat)):
            start = time.perf_counter()
            fn()
            sync()  # only here, around the measured call: nothing inside it waits for the host
            times.append(time.perf_counter() - start)
        return statistics.median(times)

    lines = [
        f"## On {name}",
        "",
        f"Batch {batch} (the paper's 4), median of {max(3, repeat)} calls after a warm-up; "
        "forward in eval mode without grad; training step: forward, multi-scale log loss, "
        "backward, fused Adam, under `torch.autocast` for bf16 / fp16 (with a gradient scaler "
        "for fp16). Peak memory: `torch.cuda.max_memory_allocated` over the training steps.",
        "",
        "| MR,TR | width | precision | forward (ms) | train step (ms) | peak memory (GiB) "
        "| paper, Table 4 |",
        "|---|---:|---|---:|---:|---:|---|",
    ]
    if configs is None:
        configs = [model_config(mr, tr, 1.0) for mr, tr in ((5, 1), (5, 2), (6, 1), (6, 2))]
    for config in configs:
        mr, tr = config.model.mr, config.model.tr
        for precision, dtype in (("fp32", None), ("bf16", torch.bfloat16), ("fp16", torch.float16)):
            torch.manual_seed(0)
            model = build_model(config).to(dev)
            x = example_input(config, batch).to(dev)
            with torch.no_grad():
                shapes = [o.shape for o in model.eval()(x[:1])]
            targets = [torch.rand(batch, *s[1:], device=dev) + 0.5 for s in shapes]
            masks = [torch.ones_like(t, dtype=torch.bool) for t in targets]
            optimizer = torch.optim.Adam(model.parameters(), lr=4e-4, fused=True)
            scaler = torch.amp.GradScaler(dev.type, enabled=dtype is torch.float16)
            autocast = {"device_type": dev.type, "dtype": dtype, "enabled": dtype is not None}

            def forward(model=model, x=x, autocast=autocast):
                model.eval()
                with torch.no_grad(), torch.autocast(**autocast):
                    return model(x)

            def train_step(
                model=model,
                x=x,
                autocast=autocast,
                optimizer=optimizer,
                scaler=scaler,
                targets=targets,
                masks=masks,
            ):
                model.train()
                optimizer.zero_grad(set_to_none=True)
                with torch.autocast(**autocast):
                    preds = model(x)
                loss = multi_scale_loss([p.float() for p in preds], targets, masks)
                scaler.scale(loss).backward()
                scaler.step(optimizer)
                scaler.update()

            t_fwd = timed(forward)
            if dev.type == "cuda":
                torch.cuda.reset_peak_memory_stats(dev)
            t_train = timed(train_step)
            peak = "n/a"  # CUDA's allocator statistics only
            if dev.type == "cuda":
                peak = f"{torch.cuda.max_memory_allocated(dev) / 2**30:.2f}"
            lines.append(
                f"| {mr},{tr} | {config.model.width} | {precision} | {ms(t_fwd)} "
                f"| {ms(t_train)} | {peak} "
                f"| {PAPER_TABLE_4.get((mr, tr), '') if precision == 'fp32' else ''} |"
            )
            del model, optimizer
    lines.append("")
    return lines
