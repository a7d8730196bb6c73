"""Inference precision: float32, or bfloat16 through autocast (matrix products in bf16, the rest
as autocast decides; on CPUs with AVX-512 BF16 / AMX and on GPUs)."""

from __future__ import annotations

import contextlib

import torch

PRECISIONS = ("fp32", "bf16")
"""``"fp32"``: plain float32; ``"bf16"``: ``torch.autocast`` with ``dtype=torch.bfloat16``."""


def check_precision(precision: str) -> str:
    """``precision`` if it is one of :data:`PRECISIONS`, else a ValueError naming it."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    return precision


def precision_context(device: torch.device | str, precision: str = "fp32"):
    """The context that runs a forward pass at ``precision`` on ``device``."""
    if check_precision(precision) == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)


__all__ = ["PRECISIONS", "check_precision", "precision_context"]
