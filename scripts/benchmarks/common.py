"""Timers and helpers shared by the sections."""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from pathlib import Path

from torch.utils.flop_counter import FlopCounterMode

from sphgnn import graph, mesh, sampling
from sphgnn.runtime import Config, load_config
from studies.profiling import (
    median_time,
)
from studies.results import study_row_config


def once(fn: Callable[[], object]) -> float:
    """Seconds taken by one call of ``fn``."""
    return median_time(fn, 1)


def ms(seconds: float) -> str:
    """Seconds as milliseconds with one decimal, for the tables."""
    return f"{seconds * 1e3:.1f}"


def clear_geometry_caches() -> None:
    """Clear the mesh, graph and sampling caches, so that the next call builds from scratch."""
    for cached in (mesh._native, mesh._get_level, graph._level_tensors):
        cached.cache_clear()
    for name in dir(sampling):
        fn = getattr(sampling, name)
        if hasattr(fn, "cache_clear"):
            fn.cache_clear()


def count_flops(fn: Callable[[], object]) -> int:
    """Floating-point operations of one call of ``fn``, as ``FlopCounterMode`` counts them."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def model_config(mr: int, tr: int = 2, width: float = 1.0, checkpointing: bool = False) -> Config:
    """The default config at ``{mr, tr}``, ``width``, 5 pools, and the panorama size of Table 1."""
    height = 2 ** (mr + tr + 1)  # Table 1: SR = MR + TR has a 2^(SR+1)-row panorama
    return load_config(
        None,
        [
            f"model.mr={mr}",
            f"model.tr={tr}",
            f"model.width={width}",
            "model.num_pools=5",
            f"model.activation_checkpointing={checkpointing}",
            f"data.height={height}",
            f"data.width={2 * height}",
        ],
    )


CONFIGS = Path(__file__).resolve().parents[2] / "configs"

FRONTIER = "Frontier at 128x256, about 0.33 GFLOP"
"""The study's group (configs/results.yaml) whose rows the training and data sections time."""


def frontier_row(label: str) -> Config:
    """The resolved config of the study's frontier row ``label`` (:data:`FRONTIER`)."""
    return study_row_config(CONFIGS, FRONTIER, label)


MEMORY_LIMIT_GIB = 20.0
"""The resident-memory budget of each memory row: what the 24 GB of the documented machine leave
to one process next to this one and the system, with headroom."""


def release_free_memory() -> None:
    """Hand this process's free heap back to the system (``malloc_trim``), so that the memory rows'
    processes have the machine (this process keeps freed memory otherwise, as the CLIs do)."""
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass
