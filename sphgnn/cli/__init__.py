"""Command-line entry points: ``sphgnn-train``, ``sphgnn-evaluate``, ``sphgnn-predict``,
``sphgnn-export``.

The same programs run as ``python scripts/train.py`` and so on. Each ``main(argv)`` returns its
exit code: 0 done, 1 some inputs failed (predict) or the loss diverged (train), 2 bad arguments,
config or files, 70 an internal error, 128 + the signal when stopped (training saved first: 130
Ctrl-C, 143 SIGTERM, 138 SIGUSR1).

Every ``main`` runs inside :func:`error_boundary`: an error of the input or the environment (a
file that cannot be read or written, a full disk, a missing optional package, a bad value) is one
line on stderr, never a traceback; ``--debug`` (or ``SPHGNN_DEBUG=1``) shows the traceback.
"""

import argparse
import ctypes
import functools
import logging
import os
import signal
import sys
from collections.abc import Callable

from .. import backend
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


EXIT_FAILED, EXIT_USAGE, EXIT_INTERNAL = 1, 2, 70
"""Exit codes: work that failed, bad arguments / config / files, a bug (``EX_SOFTWARE``)."""

DEBUG_ENV = "SPHGNN_DEBUG"
"""Set to ``1`` to see the traceback of any error (as ``--debug`` does)."""

OPTIONAL_PACKAGES = {"onnx": "onnx", "onnxruntime": "onnx", "onnxscript": "onnx"}
"""Packages of optional features -> the extra that installs them (``pip install sphgnn[X]``)."""


def command_parser(doc: str | None) -> argparse.ArgumentParser:
    """An ``ArgumentParser`` described by a CLI module's docstring, with ``--debug``."""
    parser = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--debug", action="store_true", help="show the traceback of an error (SPHGNN_DEBUG=1)"
    )
    return parser


def describe_error(exc: BaseException) -> tuple[str, int]:
    """The one line and the exit code for an error that reached a command line.

    An OS error names the file and the reason (``x.onnx: No space left on device``); a missing
    optional package names the extra that installs it; library and value errors are their
    message (they name the argument or file); an error may carry its own ``exit_code``; anything
    else is an internal error (:data:`EXIT_INTERNAL`) that asks for ``--debug``.
    """
    code = getattr(exc, "exit_code", None)
    text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    if isinstance(exc, OSError) and exc.strerror and exc.filename:
        text = f"{exc.filename}: {exc.strerror}"
        if exc.filename2:
            text = f"{exc.filename} -> {exc.filename2}: {exc.strerror}"
    elif isinstance(exc, ImportError) and exc.name and "pip install" not in text:
        extra = OPTIONAL_PACKAGES.get(exc.name.split(".")[0])
        if extra is not None:
            text = f"{exc.name} is not installed: pip install 'sphgnn[{extra}]'"
    elif _out_of_memory(exc):
        return (
            f"out of memory: {text} (a smaller model.width, batch or input needs less)",
            code or EXIT_FAILED,
        )
    elif code is None and not isinstance(exc, (ValueError, TypeError, OSError, ImportError)):
        return (
            f"internal error {type(exc).__name__}: {text} (run again with --debug for the "
            "traceback, and report it)",
            EXIT_INTERNAL,
        )
    return text, code or EXIT_USAGE


def _out_of_memory(exc: BaseException) -> bool:
    """A failed allocation: Python's, torch's OutOfMemoryError, or the CPU allocator's
    RuntimeError (``DefaultCPUAllocator: can't allocate memory``)."""
    if isinstance(exc, MemoryError) or type(exc).__name__ == "OutOfMemoryError":
        return True
    return isinstance(exc, RuntimeError) and "can't allocate memory" in str(exc)


def error_boundary(main: Callable[[list[str] | None], int]) -> Callable[[list[str] | None], int]:
    """Wrap a CLI's ``main(argv) -> exit code`` so that no error reaches the user as a traceback:
    each is printed as ``error: <one line>`` (:func:`describe_error`) and turned into its exit
    code; Ctrl-C (or a stop signal raised as a ``KeyboardInterrupt`` carrying ``signal``, as
    training's is) exits 128 + the signal. ``--debug`` / ``SPHGNN_DEBUG=1`` re-raise instead."""

    @functools.wraps(main)
    def bounded(argv: list[str] | None = None) -> int:
        args = sys.argv[1:] if argv is None else list(argv)
        debug = "--debug" in args or os.environ.get(DEBUG_ENV, "") not in ("", "0")
        try:
            backend.check_switches()  # a misspelt SPHGNN_KERNELS: before anything is written
            return main(argv)
        except KeyboardInterrupt as exc:
            if debug:
                raise
            print(f"\n{exc}" if str(exc) else "\ninterrupted", file=sys.stderr)
            return 128 + int(getattr(exc, "signal", signal.SIGINT))
        except Exception as exc:  # noqa: BLE001 - the boundary: every error becomes one line
            if debug:
                raise
            text, code = describe_error(exc)
            print(f"error: {text}", file=sys.stderr)
            return code

    return bounded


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
