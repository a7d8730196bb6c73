"""Command-line entry points: ``sphgnn-train``, ``sphgnn-evaluate``, ``sphgnn-predict``.

The same programs run as ``python scripts/train.py`` and so on. Each ``main(argv)`` returns its
exit code: 0 done, 1 some inputs failed (predict), 2 bad arguments, config or files, 130
interrupted.
"""

import argparse
import logging
import sys

from ..training import INTERPOLATIONS
from ..training.precision import PRECISIONS


def setup_logging() -> None:
    """Show the library's INFO lines (run folder, validation results) on stdout, as plain text."""
    logging.basicConfig(
        level=logging.INFO,
        format="%(message)s",
        force=True,
        handlers=[logging.StreamHandler(sys.stdout)],
    )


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
