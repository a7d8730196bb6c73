"""Whether a call is being traced: by ``torch.compile`` (or ``torch.export``) or by an ONNX export.
Traced, the layers take their plain PyTorch forms: no C++ kernel, no read of a tensor's values (a
host sync, a guard on a symbolic size) and no cache of indices."""

from __future__ import annotations

import torch


def is_traced() -> bool:
    """``torch.compiler.is_compiling()`` or ``torch.onnx.is_in_onnx_export()``. Eager calls pay
    for both: the ONNX test imports two modules each call (about 2 us), so a layer asks once."""
    return torch.compiler.is_compiling() or torch.onnx.is_in_onnx_export()


__all__ = ["is_traced"]
