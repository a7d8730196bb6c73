"""Peak training memory, a fresh process per row."""

from __future__ import annotations

from studies.profiling import (
    memory_in_subprocess,
)

from .common import MEMORY_LIMIT_GIB, model_config, release_free_memory


def section_memory(repeat: int) -> list[str]:
    """Training memory: one step in a fresh process per row, peak resident memory in all."""
    del repeat  # one step per row: the peak is the measurement
    lines = [
        "## Training memory",
        "",
        "One training step (batch `B`, width 1.0, fp32) in a fresh process per row: the peak "
        "resident memory of the whole process (`VmHWM`: Python, torch, the model, Adam's state, "
        "activations, gradients), and its resident memory once the model, optimizer and input "
        "exist. The allocator is the CLIs' (*keep*) unless marked. A watchdog stops a process "
        f"whose resident memory passes {MEMORY_LIMIT_GIB:g} GiB (what the machine's 24 leave "
        "beside this process and the system); such a row says so.",
        "",
        "| MR,TR | B | activation checkpointing | peak (MiB) | after setup (MiB) |",
        "|---|---:|---|---:|---:|",
    ]
    fits = []
    rows = [(mr, b, ckpt, "keep") for mr in (5, 6, 7) for b in (1, 4) for ckpt in (False, True)]
    rows.append((6, 4, False, "system"))
    for mr, batch, ckpt, allocator in rows:
        release_free_memory()
        r = memory_in_subprocess(
            model_config(mr, 2, 1.0, ckpt), batch, MEMORY_LIMIT_GIB, allocator=allocator
        )
        label = ("yes" if ckpt else "no") + (" (system allocator)" if allocator != "keep" else "")
        if r.get("out_of_memory"):
            lines.append(f"| {mr},2 | {batch} | {label} | > {MEMORY_LIMIT_GIB * 1024:.0f} | |")
            continue
        if allocator == "keep":
            fits.append((mr, batch, ckpt, r["peak_mib"]))
        lines.append(f"| {mr},2 | {batch} | {label} | {r['peak_mib']:.0f} | {r['setup_mib']:.0f} |")
    mr, batch, ckpt, peak = max(fits, key=lambda f: (f[0], f[1], -f[3]))
    lines += [
        "",
        f"Largest setting measured that trains within {MEMORY_LIMIT_GIB:g} GiB: **{{{mr},2}} at "
        f"batch {batch}**, {peak / 1024:.1f} GiB "
        f"({'with' if ckpt else 'without'} activation checkpointing).",
        "",
    ]
    return lines
