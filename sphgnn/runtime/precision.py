"""Precision of a forward pass: float32, or bfloat16 through autocast (matrix products in bf16, the
rest as autocast decides; fast on CPUs with AVX-512 BF16 / AMX and on GPUs, :func:`native_bf16`)."""

from __future__ import annotations

import contextlib
import logging
import platform

import torch

log = logging.getLogger(__name__)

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


def native_bf16(device: torch.device | str) -> bool:
    """Whether ``device`` multiplies bfloat16 in hardware: a CUDA GPU with bf16 (Ampere and
    later), an x86 CPU with AVX-512 BF16 or AMX tiles. Elsewhere on x86 (AVX2 only: AMD Zen 1-3,
    most laptop and desktop Intel parts) autocast to bf16 converts and multiplies in software: on
    an AMD EPYC (Zen 2) the synthetic default's training step took about 5x fp32's, the paper
    width's 55-60x (docs/benchmarks-amd.md). ``True`` where this torch cannot tell (other CPUs,
    other devices): no warning without evidence."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported(including_emulation=False)
    if device.type != "cpu" or platform.machine().lower() not in ("x86_64", "amd64"):
        return True
    names = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    probes = [getattr(torch.cpu, name, None) for name in names]
    if any(probe is None for probe in probes):
        return True
    return any(probe() for probe in probes)


def warn_if_emulated(device: torch.device | str, precision: str, what: str) -> bool:
    """Log one warning (naming ``what``, the setting that asked for it) where ``precision`` is
    bf16 on a device without :func:`native_bf16`; whether it warned."""
    if check_precision(precision) != "bf16" or native_bf16(device):
        return False
    if torch.device(device).type == "cpu":
        where = "this CPU, which has no native bfloat16 (AVX-512 BF16 or AMX): autocast emulates "
        where += "it, 4x to 60x slower than fp32 on such CPUs"
    else:
        where = f"{device}, which has no native bfloat16: autocast emulates it, slower than fp32"
    log.warning("%s=bf16 on %s; fp32 is the fast precision here", what, where)
    return True


__all__ = ["PRECISIONS", "check_precision", "native_bf16", "precision_context", "warn_if_emulated"]
