"""Time and memory of a model's forward pass and training step (used by scripts/benchmark.py and
scripts/results.py). Run :func:`profile_in_subprocess` so that the peak memory is the run's own.

    python scripts/studies/profiling.py '{"config": {...}, "batch": 4, "repeat": 3}'
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time

import cv2
import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from sphgnn import __version__
from sphgnn.losses import multi_scale_loss
from sphgnn.training import Config, build_model, example_input
from sphgnn.training.precision import precision_context


def _rss_kib(field: str) -> int:
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith(field + ":"))


def median_time(fn, repeat: int) -> float:
    """Median wall time of ``repeat`` calls of ``fn``, in seconds."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def profile_model(config: Config, batch: int = 4, repeat: int = 3, precision: str = "fp32") -> dict:
    """Forward (eval, no grad, at ``precision``) and training-step (forward, multi-scale log loss,
    backward, Adam; float32) times in seconds, their matrix-product FLOPs, the parameter count and
    the peak extra memory (MiB)."""
    torch.manual_seed(0)
    model = build_model(config)
    x = example_input(config, batch)
    with torch.no_grad():
        shapes = [o.shape for o in model(x[:1])]
    targets = [torch.rand(batch, *s[1:]) + 0.5 for s in shapes]
    masks = [torch.ones_like(t, dtype=torch.bool) for t in targets]
    optimizer = torch.optim.Adam(model.parameters(), lr=4e-4, fused=True)  # as the Trainer
    baseline = _rss_kib("VmRSS")

    def forward():
        model.eval()
        with torch.no_grad(), precision_context("cpu", precision):
            return model(x)

    def train_step():
        model.train()
        optimizer.zero_grad(set_to_none=True)
        multi_scale_loss(model(x), targets, masks).backward()
        optimizer.step()

    flops = {}
    for name, fn in (("forward", forward), ("train", train_step)):
        with FlopCounterMode(display=False) as counter:
            fn()
        flops[name] = counter.get_total_flops()
    return {
        "forward": median_time(forward, repeat),
        "train": median_time(train_step, repeat),
        "forward_flops": flops["forward"],
        "train_flops": flops["train"],
        "parameters": sum(p.numel() for p in model.parameters()),
        "batch": batch,
        "memory_mib": (_rss_kib("VmHWM") - baseline) / 1024,
    }


def machine_description() -> str:
    """CPU model, cores, memory and the versions that matter, for benchmark and results reports."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(
                line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")
            )
    except (OSError, StopIteration):
        pass
    try:
        mem = f", {os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GiB RAM"
    except (ValueError, OSError, AttributeError):
        mem = ""
    return (
        f"{cpu}, {os.cpu_count()} cores{mem}; Python {platform.python_version()}, "
        f"torch {torch.__version__}, "
        f"numpy {np.__version__}, OpenCV {cv2.__version__}, sphgnn {__version__}"
    )


def profile_in_subprocess(
    config: Config, batch: int = 4, repeat: int = 3, precision: str = "fp32"
) -> dict:
    """:func:`profile_model` in a fresh Python process (this file run as a script)."""
    arg = json.dumps(
        {"config": config.to_dict(), "batch": batch, "repeat": repeat, "precision": precision}
    )
    out = subprocess.run(
        [sys.executable, __file__, arg], check=True, capture_output=True, text=True
    ).stdout
    return json.loads(out.splitlines()[-1])


__all__ = ["machine_description", "median_time", "profile_in_subprocess", "profile_model"]


if __name__ == "__main__":
    request = json.loads(sys.argv[1])
    config = Config.from_dict(request["config"])
    args = request["batch"], request["repeat"], request.get("precision", "fp32")
    print(json.dumps(profile_model(config, *args)))
