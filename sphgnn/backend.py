"""Global switches of the layers' execution paths (as PyG's ``torch_geometric.backend``).

Every switch changes how a result is computed, never what it is: each fast path is tested against
the reference it replaces. Set them as module attributes, or for a block with :func:`switches`::

    with sphgnn.backend.switches(chunk_rows=0, gather_backward="scatter"):
        out = model(x)   # the reference paths
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

chunk_rows: int = 1024
"""Output rows per chunk of a LayoutStencil's no-grad CPU inference
(:class:`~sphgnn.nn.OrderedNeighbourConv`): at 64 to 512 channels a chunk's stencils are 1 to
8 MiB, about what the caches of a core hold; 0 gathers each layer's stencils whole first."""

gather_backward: str = "auto"
"""How the backward pass of a layout gather (:class:`~sphgnn.nn.GroupedLayout`: the stencil,
pooling, unpooling and packing gathers) sums the gradient of the rows read more than once:
``"gather"`` reads, for each source row, the positions that read it (every row of a closed mesh
is read equally often: one gather and contiguous adds, no scattered ones; on the CPU the same
sums in the same order, equal to the last bit); ``"scatter"``:
autograd's ``index_select`` backward (``index_add_``), the reference; ``"auto"``: the gather up
to :data:`gather_backward_max_channels` channels (:data:`kernel_gather_backward_max_channels`
where the C++ kernel sums the reads, :data:`kernels`), where it is faster (docs/benchmarks.md),
the scatter above."""

gather_backward_max_channels: int = 64
"""The widest features whose gathers ``gather_backward = "auto"`` differentiates by a gather of
PyTorch operations (an ``index_select`` and a sum)."""

kernel_gather_backward_max_channels: int = 256
"""The same with the C++ kernel's one-pass sum (:func:`sphgnn.nn.kernels.gather_sum`)."""

GATHER_BACKWARDS = ("auto", "gather", "scatter")

batch_norm: str = "auto"
"""How :class:`~sphgnn.nn.NodeBatchNorm` normalises with batch statistics (training):
``"fused"``: :func:`~sphgnn.nn.functional.batch_norm_act`, BatchNorm, residual and ReLU in one
autograd node over folded rows; ``"native"``: ``torch.nn.BatchNorm1d`` then the add and
``relu`` (the reference); ``"auto"``: fused on the CPU below :data:`batch_norm_max_channels`
channels (:data:`kernel_batch_norm_max_channels` with the C++ kernels), where it is faster
(docs/benchmarks.md), native elsewhere. Traced code
(``torch.compile``, exports) and running statistics (eval) always take the native path."""

batch_norm_max_channels: int = 64
"""The widest features that ``batch_norm = "auto"`` normalises by the fused path of PyTorch
operations."""

kernel_batch_norm_max_channels: int = 512
"""The same for the fused path in the C++ kernels (:data:`kernels`)."""

BATCH_NORMS = ("auto", "fused", "native")

stencil_linear: str = "auto"
"""How a :class:`~sphgnn.nn.GroupedLayout`'s mesh convolution
(:class:`~sphgnn.nn.MeshConv`, :class:`~sphgnn.nn.OrientedMeshConv`) gathers its stencils and
multiplies them by each class's weights: ``"fused"``: the C++ kernel
(:func:`~sphgnn.nn.functional.stencil_linear`: each input value read from its row straight into
the product, forward and backward; no ``[R, 4 C]`` stencil tensor), wherever it runs (float32 on
a CPU with AVX2 and FMA or AVX-512F, :data:`kernel_isa`; the :data:`kernels` allowed, not
traced; under autocast only up to :data:`kernel_stencil_linear_autocast_max_channels`: the bf16
products on AMX tiles, :data:`kernel_stencil_linear_amx`, or elsewhere the fp32 kernel in
training only);
``"composed"``: the gather, then the batched product (the reference); ``"auto"``: fused up to
:data:`kernel_stencil_linear_max_channels` channels in and out, where it is faster
(docs/benchmarks.md)."""

kernel_stencil_linear_max_channels: int = 128
"""The widest input or output features that ``stencil_linear = "auto"`` fuses (wider, the
library's product on the gathered stencils is faster: its tiles reuse each weight more)."""

kernel_stencil_linear_amx: bool = True
"""Under CPU bf16 autocast (``train.precision: bf16``, ``--precision bf16``), on a CPU with
AMX-BF16 (Intel Sapphire Rapids and later), up to
:data:`kernel_stencil_linear_autocast_max_channels`: the fused stencil product's forward and
weight gradient multiply on AMX tiles, their operands rounded to bf16, the sums, the features and
the gradients in fp32 (the input gradient is the fp32 kernel's), in training and inference.
Rounding the features and gradients between layers to bf16 as well cost the synthetic default's
accuracy (3 of 3 seeds). ``False``: the route of CPUs without AMX (the fp32 kernel in training,
the library's bf16 product in inference)."""

kernel_stencil_linear_autocast_max_channels: int = 48
"""Under CPU autocast: the widest input or output features that take the kernels (``stencil_linear``
``"auto"`` or ``"fused"``): on AMX the bf16 products (:data:`kernel_stencil_linear_amx`),
elsewhere in training only the fp32 kernel (the layer's input cast to fp32, its output fp32).
Wider, the library's bf16 product reuses each weight more: with the AMX kernels up to 128
channels the paper width's bf16 step took 0.67x fp32's, up to 48 0.52x (paired). At these widths
the bf16 product gains little while the gathered stencil tensor, saved for the backward pass,
costs the most. ``0``: every layer takes the bf16 product."""

STENCIL_LINEARS = ("auto", "fused", "composed")

kernels: str = os.environ.get("SPHGNN_KERNELS", "auto")
"""Whether sphgnn's C++ CPU kernels run (:mod:`sphgnn.nn.kernels`): the gather backward's sum of
each row's readers, the fused BatchNorm, the max pooling of a face's children and the fused
stencil product (:data:`stencil_linear`), each one pass over the features instead of several
PyTorch operations. ``"auto"``: built on first use and used on
the CPU (where the build fails, a warning and the PyTorch compositions); ``"cpp"``: the kernels,
an error where they cannot be built; ``"torch"``: the PyTorch compositions, the reference. The
environment variable ``SPHGNN_KERNELS`` sets it for a whole process (the command lines)."""

KERNELS = ("auto", "cpp", "torch")

kernel_isa: str = "auto"
"""The widest vector instruction set the C++ kernels (:data:`kernels`) may run: ``"auto"`` or
``"avx512"``: the CPU's widest, AVX-512F, else AVX2 with FMA, else none; ``"avx2"``: at most AVX2
(on an AVX-512 CPU too: the AMX kernels then stand aside); ``"scalar"``: no vector code (the fused
stencil product then stands aside, :data:`stencil_linear`, and the other kernels run their scalar
loops). The vector kernels keep the same 16-lane layouts whatever the set, so AVX2 and AVX-512
give the same results to the bit (:func:`sphgnn.nn.kernels.isa` says which runs)."""

KERNEL_ISAS = ("auto", "avx512", "avx2", "scalar")

_SWITCHES = {
    "chunk_rows": None,
    "gather_backward": GATHER_BACKWARDS,
    "gather_backward_max_channels": None,
    "kernel_gather_backward_max_channels": None,
    "batch_norm": BATCH_NORMS,
    "batch_norm_max_channels": None,
    "kernel_batch_norm_max_channels": None,
    "stencil_linear": STENCIL_LINEARS,
    "kernel_stencil_linear_max_channels": None,
    "kernel_stencil_linear_amx": (True, False),
    "kernel_stencil_linear_autocast_max_channels": None,
    "kernels": KERNELS,
    "kernel_isa": KERNEL_ISAS,
}


def check(name: str, value: object) -> None:
    """Raise ``ValueError`` naming switch ``name`` when it does not take ``value`` (the layers
    check the value they read: a switch may be set as a plain attribute or, for ``kernels``, by
    the environment)."""
    choices = _SWITCHES[name]
    if choices is not None and value not in choices:
        source = " (or SPHGNN_KERNELS)" if name == "kernels" else ""
        raise ValueError(f"sphgnn.backend.{name}{source} must be one of {choices}, got {value!r}")


def check_switches() -> None:
    """Raise ``ValueError`` naming the first switch of this module that holds a value it does not
    take (the command lines call this first: a misspelt ``SPHGNN_KERNELS`` ends them before any
    work, not at the first batch)."""
    for name in _SWITCHES:
        check(name, globals()[name])


@contextlib.contextmanager
def switches(**values: object) -> Iterator[None]:
    """Set switches of this module for the block, then restore them."""
    unknown = sorted(set(values) - set(_SWITCHES))
    if unknown:
        raise ValueError(f"unknown sphgnn.backend switch(es) {unknown}")
    for name, value in values.items():
        check(name, value)
    saved = {name: globals()[name] for name in values}
    globals().update(values)
    try:
        yield
    finally:
        globals().update(saved)


__all__ = [
    "BATCH_NORMS",
    "GATHER_BACKWARDS",
    "KERNELS",
    "KERNEL_ISAS",
    "STENCIL_LINEARS",
    "batch_norm",
    "batch_norm_max_channels",
    "check",
    "check_switches",
    "chunk_rows",
    "gather_backward",
    "gather_backward_max_channels",
    "kernel_batch_norm_max_channels",
    "kernel_gather_backward_max_channels",
    "kernel_isa",
    "kernel_stencil_linear_amx",
    "kernel_stencil_linear_autocast_max_channels",
    "kernel_stencil_linear_max_channels",
    "kernels",
    "stencil_linear",
    "switches",
]
