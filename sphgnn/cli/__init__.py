"""Command-line entry points: ``sphgnn-train``, ``sphgnn-evaluate``, ``sphgnn-predict``.

The same programs run as ``python scripts/train.py`` and so on. Each ``main(argv)`` returns its
exit code: 0 done, 1 some inputs failed (predict) or the loss diverged (train), 2 bad arguments,
config or files, 128 + the
signal when training was stopped and saved (130 Ctrl-C, 143 SIGTERM, 138 SIGUSR1).
"""

import argparse
import ctypes
import logging
import os
import sys

from ..runtime import INTERPOLATIONS
from ..runtime.precision import PRECISIONS


def setup_logging() -> None:
    """Show the library's INFO lines (run folder, validation results) on stdout, as plain text."""
    logging.basicConfig(
        level=logging.INFO,
        format="%(message)s",
        force=True,
        handlers=[logging.StreamHandler(sys.stdout)],
    )


ALLOCATOR_ENV = "SPHGNN_ALLOCATOR"
"""Set to ``system`` to leave glibc's allocator as it is (see :func:`keep_freed_memory`)."""

_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4  # glibc's mallopt parameters (malloc.h)


def keep_freed_memory() -> bool:
    """Let glibc keep freed memory for reuse instead of handing it back to the system.

    By default glibc serves every allocation above its mmap threshold with a fresh ``mmap`` and
    unmaps it when freed, so each large tensor of each layer is page-faulted in again (the
    neighbour gathers of a forward pass fault 100k-260k pages). Serving them from the heap and
    not trimming it (``mallopt``: no mmap, trim threshold 2 GiB) gives identical results in about
    0.6-0.9x the time, for a peak resident memory up to about 15% higher, and the process keeps
    its peak until it ends (docs/benchmarks.md measures both). The CLIs call this first; importing
    sphgnn does not. It does nothing, and returns ``False``, without glibc, when
    ``SPHGNN_ALLOCATOR=system``, or when a ``MALLOC_*`` variable already tunes the allocator.
    """
    if os.environ.get(ALLOCATOR_ENV, "keep") == "system":
        return False
    if any(name.startswith("MALLOC_") for name in os.environ):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))


def add_inference_options(parser: argparse.ArgumentParser, target: str) -> None:
    """``--device``, ``--interpolation`` and ``--precision``, shared by evaluate and predict."""
    parser.add_argument("--device", default="auto")
    parser.add_argument(
        "--interpolation",
        choices=INTERPOLATIONS,
        help=f"sphere output -> {target} (default: the run's model.interpolation)",
    )
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="fp32",
        help="bf16: autocast to bfloat16 (fast on CPUs with AVX-512 BF16 / AMX and on GPUs)",
    )
