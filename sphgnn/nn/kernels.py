"""sphgnn's CPU kernels (``sphgnn/csrc/*.cpp``): built once per machine, just in time,
with torch's C++ extension tooling (a C++ compiler, and ninja: a dependency of sphgnn), then
loaded as ``torch.ops.sphgnn``.

They do in one pass over node features what :mod:`sphgnn.nn.functional` otherwise composes from
several PyTorch operations: the backward pass of a gather that reads each row ``k`` times
(:func:`gather_sum`), BatchNorm with its residual and ReLU, the maximum of a face's children
(max pooling), and the stencil gather with the product per orientation class of a mesh
convolution (``stencil_linear_impl.h``: float32; ``stencil_linear_amx.cpp``: its products in
bfloat16 on AMX tiles, for bf16 autocast; no stencil tensor is made), each forward and backward;
the stencil product and BatchNorm as C++ autograd nodes (``autograd.cpp``: one operator call a
layer from Python, the backward without Python).
Each is compiled for AVX-512F, for AVX2 with FMA and without vectors (``isa_*.cpp``) and runs the
widest the CPU has (:func:`isa`; ``sphgnn.backend.kernel_isa`` limits it). The PyTorch
compositions stay the reference: ``sphgnn.backend.kernels = "torch"`` selects them, and the tests
check each kernel against its reference.

The build takes about a minute on 2 cores and is kept in ``$TORCH_EXTENSIONS_DIR`` (torch's default:
``~/.cache/torch_extensions``), in a folder named by a hash of the sources and their header,
the flags and the torch version, so a change to any of them builds anew and processes sharing
the folder wait for one build.
Where it cannot be built (no compiler), ``kernels = "auto"`` warns once and uses the reference;
``kernels = "cpp"`` raises; ``SPHGNN_KERNELS=torch`` in the environment never builds them.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import sys
import warnings
from pathlib import Path

import torch
from torch import Tensor

from .. import backend

_CSRC = Path(__file__).resolve().parent.parent / "csrc"
SOURCES = tuple(sorted(_CSRC.glob("*.cpp")))
HEADERS = tuple(sorted(_CSRC.glob("*.h")))
FLAGS = ("-O3",)
DTYPES = (torch.float32, torch.float64, torch.bfloat16)

log = logging.getLogger(__name__)
_state: dict[object, object] = {}  # "ops": the loaded namespace, or "error": why it failed


def build_directory() -> Path:
    """Where the kernels are built: a folder of ``$TORCH_EXTENSIONS_DIR`` (torch's default root)
    named by a hash of the sources and headers, the flags, torch's version and the Python ABI."""
    from torch.utils.cpp_extension import get_default_build_root

    key = hashlib.sha256()
    for source in SOURCES + HEADERS:
        key.update(source.read_bytes())
    for part in (" ".join(FLAGS).encode(), torch.__version__.encode()):
        key.update(part)
    key.update(f"{sys.version_info[:2]}{sys.abiflags}".encode())
    root = os.environ.get("TORCH_EXTENSIONS_DIR") or get_default_build_root()
    return Path(root) / f"sphgnn_cpu_{key.hexdigest()[:16]}"


def _load() -> object:
    """Build (once per machine) and load the kernels: ``torch.ops.sphgnn``."""
    from torch.utils.cpp_extension import load

    folder = build_directory()
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / "sphgnn_cpu.so").exists():
        log.warning("building sphgnn's CPU kernels once (about a minute) in %s", folder)
    # torch runs `ninja` from PATH: the Python environment's own (pip's ninja) where none is there
    path = os.environ.get("PATH")
    os.environ["PATH"] = os.pathsep.join([path or os.defpath, str(Path(sys.executable).parent)])
    try:
        load(
            name="sphgnn_cpu",
            sources=[str(s) for s in SOURCES],
            extra_cflags=[*FLAGS, "-fopenmp"],
            extra_ldflags=["-fopenmp"],
            build_directory=str(folder),
            is_python_module=False,
            verbose=False,
        )
    finally:
        if path is None:
            os.environ.pop("PATH", None)
        else:
            os.environ["PATH"] = path
    return torch.ops.sphgnn


def _apply_isa(namespace: object) -> None:
    """Pass ``sphgnn.backend.kernel_isa`` to the kernels when it changed (a string compare a
    call); ``_state["isa"]``: the instruction set they then run."""
    wanted = backend.kernel_isa
    if _state.get("isa_limit") != wanted:
        backend.check("kernel_isa", wanted)
        _state["isa"] = namespace.limit_isa("avx512" if wanted == "auto" else wanted)
        _state["isa_limit"] = wanted


def _count_flops(namespace: object) -> None:
    """Tell ``torch.utils.flop_counter`` the fused stencil product's FLOPs (``2 R 4C C_out``
    each way, as the gather and products it replaces count), so that ``FlopCounterMode``
    measures a model that runs it as one that does not."""
    from torch.utils import flop_counter

    def forward(x, index, weight, *args, out_shape=None, **kwargs) -> int:
        return 2 * out_shape[0] * out_shape[1] * weight[1]

    def backward_input(grad, inverse, weight, *args, out_shape=None, **kwargs) -> int:
        return 2 * grad[0] * grad[1] * weight[1]

    def backward_weight(grad, x, *args, out_shape=None, **kwargs) -> int:
        return 2 * grad[0] * grad[1] * out_shape[1]

    # the autograd node's operator, which a counter sees only under inference mode (no autograd
    # key): elsewhere it sees the products the node calls
    def node(x, index, inverse, weight, *args, out_shape=None, **kwargs) -> int:
        return 2 * out_shape[0] * out_shape[1] * weight[1]

    formulas = {
        namespace.stencil_linear: forward,
        namespace.stencil_linear_amx: forward,
        namespace.stencil_linear_backward_input: backward_input,
        namespace.stencil_linear_backward_weight: backward_weight,
        namespace.stencil_linear_amx_backward_weight: backward_weight,
        namespace.stencil_linear_autograd: node,
    }
    for target, formula in formulas.items():
        if target not in flop_counter.flop_registry:  # a second load registers nothing
            flop_counter.register_flop_formula(target)(formula)


@functools.cache  # once a process
def _register_fakes() -> None:
    """Each operator's fake implementation (the shapes and dtypes of its outputs, from its
    inputs' alone), so that ``torch.compile`` traces the kernels as opaque calls: the autograd
    nodes of ``autograd.cpp`` are traced through, their forward and backward operators kept in
    the graphs. ``torch.library.opcheck`` holds each to its kernel (``tests/test_compile.py``)."""

    def fake(name: str):
        return torch.library.register_fake(f"sphgnn::{name}")

    def statistics(x: Tensor) -> torch.dtype:  # the kernels' compute type
        return torch.float64 if x.dtype == torch.float64 else torch.float32

    @fake("gather_sum")
    def _(src, index, reads):
        return src.new_empty(index.shape[0] // reads, src.shape[1])

    @fake("max_children")
    def _(x):
        shape = (x.shape[0] // 4, x.shape[1])
        return x.new_empty(shape), x.new_empty(shape, dtype=torch.uint8)

    @fake("max_children_backward")
    def _(grad, which):
        return grad.new_empty(4 * grad.shape[0], grad.shape[1])

    @fake("batch_norm_act")
    def _(x, weight, bias, residual, eps, relu):
        channels = x.shape[1]
        stats = [x.new_empty(channels, dtype=statistics(x)) for _ in range(3)]
        return torch.empty_like(x), *stats

    @fake("batch_norm_act_backward")
    def _(grad, x, y, mean, invstd, weight, relu, residual):
        channels = x.shape[1]
        sums = [x.new_empty(channels, dtype=statistics(x)) for _ in range(2)]
        return torch.empty_like(x), *sums, torch.empty_like(x) if residual else x.new_empty(0)

    @fake("batch_norm_act_autograd")
    def _(x, weight, bias, residual, running_mean, running_var, tracked, momentum, eps, relu):
        channels = x.shape[1]
        stats = [x.new_empty(channels, dtype=statistics(x)) for _ in range(2)]
        return torch.empty_like(x), *stats

    def product(x, index, weight, bias, classes, *args):
        return x.new_empty(index.shape[0] // 4, weight.shape[0] // classes, dtype=torch.float32)

    for name in ("stencil_linear", "stencil_linear_amx"):
        fake(name)(product)

    @fake("stencil_linear_autograd")
    def _(x, index, inverse, weight, bias, classes, amx):
        return product(x, index, weight, bias, classes)

    @fake("stencil_linear_backward_input")
    def _(grad, inverse, weight, classes, sources):
        return grad.new_empty(sources, weight.shape[1] // 4)

    def weight_gradient(grad, x, index, classes):
        return grad.new_empty(classes * grad.shape[1], 4 * x.shape[1])

    for name in ("stencil_linear_backward_weight", "stencil_linear_amx_backward_weight"):
        fake(name)(weight_gradient)


def ops() -> object | None:
    """``torch.ops.sphgnn`` when ``sphgnn.backend.kernels`` allows the kernels and they are
    built (building them on the first eager call: compiled code takes them once loaded);
    ``None`` for the reference path."""
    mode = backend.kernels
    backend.check("kernels", mode)
    if mode == "torch":
        return None
    if "ops" not in _state and "error" not in _state:
        if torch.compiler.is_compiling():  # a build cannot be traced: an eager call loads them
            if mode == "cpp":
                raise RuntimeError(
                    "sphgnn.backend.kernels = 'cpp': the kernels load in an eager call, not "
                    "while compiling (sphgnn.nn.tracing.prepare_to_compile makes one)"
                )
            return None
        try:
            namespace = _load()
        except Exception as error:  # no compiler, no ninja, a failed build: the reference path
            _state["error"] = f"{type(error).__name__}: {str(error).strip().splitlines()[-1]}"
            if mode == "auto":
                warnings.warn(
                    "sphgnn: the CPU kernels could not be built, so the PyTorch reference "
                    f"paths run instead (slower, the same results): {_state['error']}. "
                    "Set sphgnn.backend.kernels = 'torch' to skip the build.",
                    RuntimeWarning,
                    stacklevel=3,
                )
        else:
            _count_flops(namespace)
            _register_fakes()
            _state["ops"] = namespace
    if "ops" in _state:
        _apply_isa(_state["ops"])
        return _state["ops"]
    if mode == "cpp":
        raise RuntimeError(f"sphgnn.backend.kernels = 'cpp': the build failed: {_state['error']}")
    return None


def available(*tensors: Tensor) -> object | None:
    """The kernels' namespace when every tensor is a CPU tensor of a dtype they take and the
    backend allows them; else ``None``."""
    if any(t.device.type != "cpu" or t.dtype not in DTYPES for t in tensors):
        return None
    return ops()


def isa() -> str | None:
    """The vector instruction set the kernels run: ``"avx512"``, ``"avx2"`` or ``"scalar"``
    (the CPU's widest within ``sphgnn.backend.kernel_isa``); ``None`` where they do not run
    (:data:`sphgnn.backend.kernels`, no build)."""
    return None if ops() is None else str(_state["isa"])


def stencil_linear_ops(*tensors: Tensor) -> object | None:
    """The kernels' namespace when their fused stencil product
    (:func:`sphgnn.nn.functional.stencil_linear`) runs on these tensors: float32 CPU tensors,
    the kernels allowed and built, and vectors (AVX2 with FMA or AVX-512F, :func:`isa`); else
    ``None``."""
    if any(t.device.type != "cpu" or t.dtype != torch.float32 for t in tensors):
        return None
    namespace = ops()
    if namespace is None or _state["isa"] == "scalar":
        return None
    return namespace


def stencil_linear_amx_ops(*tensors: Tensor) -> object | None:
    """The kernels' namespace when their bf16 stencil product on AMX tiles
    (``stencil_linear_amx.cpp``: layers under bf16 autocast) runs on these parameters: float32
    CPU tensors, the kernels allowed and built, a CPU with AMX-BF16 whose tile state the
    operating system grants; else ``None``."""
    namespace = stencil_linear_ops(*tensors)
    if namespace is None:
        return None
    key = ("amx", _state["isa"])  # AMX needs AVX-512 (kernel_isa)
    if key not in _state:
        _state[key] = bool(namespace.stencil_linear_amx_supported())
    return namespace if _state[key] else None


def gather_sum(src: Tensor, index: Tensor, reads: int) -> Tensor:
    """``src.index_select(0, index).view(reads, -1, C).sum(0)`` in one pass: ``[R, C]`` from
    ``src`` ``[M, C]`` and ``index`` ``[reads R]``; the kernel where :func:`available`, else that
    expression."""
    kernels = available(src)
    if kernels is None or src.dim() != 2:
        g = src.index_select(0, index)
        return g.view(reads, -1, *src.shape[1:]).sum(0)
    return kernels.gather_sum(src, index, reads)  # rows apart as they are (a slice of columns)


__all__ = [
    "DTYPES",
    "HEADERS",
    "SOURCES",
    "available",
    "build_directory",
    "gather_sum",
    "isa",
    "ops",
    "stencil_linear_amx_ops",
    "stencil_linear_ops",
]
