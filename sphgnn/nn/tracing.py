"""Whether a call is being traced, and by what.

Traced, by ``torch.compile``, ``torch.export`` or an ONNX export, the layers read no tensor's
values (a host sync, a guard on a symbolic size), fill no cache of indices and build no kernels.
Under ``torch.compile`` the C++ kernels still run, as opaque operators (:mod:`sphgnn.nn.kernels`
registers their fake implementations), and the layers read the caches an eager call filled
(:func:`prepare_to_compile`); an export, whose graph must run without sphgnn, gets the plain
PyTorch forms and builds its indices in the graph.
"""

from __future__ import annotations

import torch
from torch import nn


def is_traced() -> bool:
    """``torch.compiler.is_compiling()`` (also true under ``torch.export``) or
    ``torch.onnx.is_in_onnx_export()``. Eager calls pay for both: the ONNX test imports two
    modules each call (about 2 us), so a layer asks once."""
    return torch.compiler.is_compiling() or torch.onnx.is_in_onnx_export()


def is_exporting() -> bool:
    """``torch.export`` or an ONNX export: the traced graph takes no C++ kernel."""
    return torch.compiler.is_exporting() or torch.onnx.is_in_onnx_export()


def prepare_to_compile(module: nn.Module, *args, **kwargs) -> None:
    """Run ``module(*args, **kwargs)`` once eagerly, without autograd and in eval mode (its mode
    restored after), so that its layers cache what compiled code reads but cannot build: the
    gathers' inverses of this batch size (the C++ kernels' backward needs them; without them a
    compiled layer takes the PyTorch path) and the kernels themselves (built and loaded).
    Nothing else changes: no running statistic, no parameter, no random number. Call it before
    the first compiled call at each batch size (:class:`~sphgnn.training.Trainer` with
    ``train.compile`` does)."""
    training = module.training
    try:
        with torch.no_grad():
            module.eval()(*args, **kwargs)
    finally:
        module.train(training)


__all__ = ["is_exporting", "is_traced", "prepare_to_compile"]
