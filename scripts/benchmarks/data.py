"""Synthetic rendering and the loading pipeline."""

from __future__ import annotations

import statistics

from studies.profiling import profile_in_subprocess

from .common import frontier_row, model_config, ms, once


def section_data(repeat: int) -> list[str]:
    """Markdown lines of the data section: synthetic rendering and the loading pipeline's rate."""
    import tempfile

    from sphgnn.data import SyntheticPanoramas, ToSphere, render_panorama
    from sphgnn.data.transforms import training_transforms

    lines = ["## Data", ""]
    count = max(4, repeat)
    for h, w in ((256, 512), (512, 1024)):
        t = statistics.median(once(lambda i=i: render_panorama(0, i, h, w)) for i in range(count))
        lines.append(
            f"Synthetic render {h}x{w}: **{ms(t)} ms** per panorama "
            f"(median of {count} scenes, one process)."
        )
    lines += [
        "",
        "Full loading pipeline in one process (render, read the cached `.npz`, or take the "
        "panorama kept in memory (`data.memory_cache_mb`, the default); random yaw + flip + "
        "colour jitter, sample to the sphere at SR = MR + TR with targets for output stages "
        "0..3), samples per second, beside what the training step asks for: the batch-4 fp32 "
        "step of the model trained at that size (a fresh process, median of 2 steps) as samples "
        "per second. At 128x256 that is the study's frontier sphere row ({4,2}, width 0.29); at "
        "the larger sizes the paper's width 1.0. Without workers (`data.num_workers: 0`, the "
        "default) loading and the step take turns, so the loader's share of an epoch is the step's "
        "demand over the loader's rate.",
        "",
        "| MR,TR | panorama | render each time | from the on-disk cache | kept in memory "
        "| kept, with a random 3-D rotation too | the training step's demand |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    demands = {
        (4, 2): frontier_row("SphereDepth {4,2} (width 0.29)"),
        (5, 2): model_config(5, 2, 1.0),
        (6, 2): model_config(6, 2, 1.0),
    }
    ways = (  # where each read comes from, and whether a 3-D rotation is added
        ({"memory_mb": 0}, 0),
        ({"memory_mb": 0, "cache": True}, 0),
        ({}, 0),
        ({}, 180),
    )
    for (mr, tr), (h, w) in (((4, 2), (128, 256)), ((5, 2), (256, 512)), ((6, 2), (512, 1024))):
        to_sphere = ToSphere(mr, tr, stages=(0, 1, 2, 3), max_depth=16)
        with tempfile.TemporaryDirectory() as cache:
            rates = []
            for kwargs, degrees in ways:
                kwargs = dict(kwargs)
                if kwargs.pop("cache", False):
                    kwargs["cache_dir"] = cache
                ds = SyntheticPanoramas(
                    "train",
                    sizes=(count, 0, 0),
                    height=h,
                    width=w,
                    to_sphere=to_sphere,
                    transform=training_transforms(rotation_degrees=degrees),
                    **kwargs,
                )
                ds[0]  # sampling maps, first render into the caches
                for i in range(count):
                    ds.read(i)
                rates.append(count / once(lambda ds=ds: [ds[i] for i in range(count)]))
        step = profile_in_subprocess(demands[mr, tr], batch=4, repeat=2)["train"]
        cells = " | ".join(f"{rate:.1f}" for rate in rates)
        lines.append(f"| {mr},{tr} | {h}x{w} | {cells} | {4 / step:.1f} |")
    lines.append("")
    return lines
