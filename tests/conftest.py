"""Shared fixtures: the repository root, tiny run configs, the mesh convolution's reference formula.

Tolerances across the suite follow one rule, stated here once:

- float64, one formula evaluated two ways (a path against the loop-by-loop reference, geometry
  against its closed form): 1e-12, the rounding of a few dozen terms;
- float32, the same numbers summed in another order (gather vs scatter, a batch vs single
  graphs, recomputation under activation checkpointing): rtol 1e-5, atol 1e-6 (gradients, which
  sum over every node, 1e-4 / 1e-5);
- values that went through float32 storage (PyG positions, trimesh, PLY files): 1e-6 .. 1e-5;
- anything else says why where it is used.
"""

from pathlib import Path

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from sphgnn.runtime import Config, load_config
from sphgnn.testing import reference_conv

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def root() -> Path:
    """The repository root (configs/, scripts/)."""
    return ROOT


def make_tiny_config(tmp_path: Path, *overrides: str) -> Config:
    """configs/synthetic.yaml shrunk to seconds: 8/2/2 panoramas at 32x64 (SR 4 = MR 3 + TR 1)."""
    return load_config(
        ROOT / "configs" / "synthetic.yaml",
        [
            "data.height=32",
            "data.width=64",
            "data.synthetic_sizes=[8,2,2]",
            "model.mr=3",
            "model.tr=1",
            "model.width=0.125",
            "train.batch_size=2",
            "train.epochs=2",
            "train.panels=1",
            "train.log_every=1",
            f"output.dir={tmp_path}",
            "output.name=run",
            *overrides,
        ],
    )


@pytest.fixture(scope="session")
def tiny_config():
    """``tiny_config(tmp_path, *overrides)``: a run of seconds in ``tmp_path/run``."""
    return make_tiny_config


@pytest.fixture(scope="session")
def naive_mesh_conv():
    """``naive_mesh_conv(conv, x, edge_index, edge_type, orientation=None)``: Eq. (2) by loops
    (the oracle sphgnn ships, :func:`sphgnn.testing.reference_conv`)."""
    return reference_conv


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """best.pt of a one-epoch tiny run (shared by the tests of a module)."""
    from sphgnn.training import Trainer

    tmp = tmp_path_factory.mktemp("ckpt")
    Trainer(make_tiny_config(tmp, "train.epochs=1"), progress=False).fit()
    return tmp / "run" / "best.pt"


class _KernelCalls(TorchDispatchMode):
    """Records the name of each ``torch.ops.sphgnn`` operator dispatched, in order: those called
    from Python and those the C++ autograd nodes call (``sphgnn/csrc/autograd.cpp``; under
    inference mode, which has no autograd key, the node's own operator instead)."""

    def __init__(self):
        super().__init__()
        self.calls: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        namespace, _, name = func._schema.name.partition("::")
        if namespace == "sphgnn":
            self.calls.append(name)
        return func(*args, **(kwargs or {}))


@pytest.fixture
def kernel_calls():
    """The names of the sphgnn operators dispatched during the test, in order (a list the test
    may clear): the kernels that ran, forward and backward."""
    with _KernelCalls() as mode:
        yield mode.calls


@pytest.fixture
def kernel_call_recorder():
    """``with kernel_call_recorder() as mode:`` records ``mode.calls`` as :func:`kernel_calls`
    does, inside the block only (``torch.compile`` traces nothing under a dispatch mode)."""
    return _KernelCalls


def _under_isa(request):
    """Run the test under ``sphgnn.backend.kernel_isa = request.param``; skip it where the
    kernels do not run that instruction set here (no build, or a CPU without it)."""
    from sphgnn import backend
    from sphgnn.nn import kernels

    with backend.switches(kernel_isa=request.param):
        if kernels.isa() != request.param:
            pytest.skip(f"the C++ kernels do not run {request.param} here")
        yield request.param


@pytest.fixture(params=["avx512", "avx2", "scalar"])
def kernel_isa(request):
    """Each instruction set the C++ kernels run on this CPU (AVX-512F, AVX2, none), the test
    run under it (``sphgnn.backend.kernel_isa``)."""
    yield from _under_isa(request)


@pytest.fixture(params=["avx512", "avx2"])
def vector_isa(request):
    """The same for the vector instruction sets only (the fused stencil product needs one)."""
    yield from _under_isa(request)


@pytest.fixture(scope="session")
def at_thread_counts():
    """``at_thread_counts(fn)``: ``[fn() on 1 torch thread, fn() on 2]``, the caller's thread
    count restored after (for results that must not depend on it)."""

    def run(fn):
        threads = torch.get_num_threads()
        try:
            results = []
            for n in (1, 2):
                torch.set_num_threads(n)
                results.append(fn())
            return results
        finally:
            torch.set_num_threads(threads)

    return run
