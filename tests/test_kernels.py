"""sphgnn's C++ CPU kernels (sphgnn.nn.kernels) against the PyTorch compositions they replace, on
each instruction set the CPU runs (AVX-512F, AVX2, none), and the switches that choose between
them."""

import pytest
import torch

from sphgnn import backend
from sphgnn.nn import NodeBatchNorm, functional, kernels


@pytest.fixture
def ops(kernel_isa):
    return kernels.ops()  # under each instruction set this CPU runs (kernel_isa skips the rest)


@pytest.fixture
def built():
    """The kernels under the widest instruction set this CPU runs."""
    namespace = kernels.ops()
    if namespace is None:
        pytest.skip("the C++ kernels could not be built here")
    return namespace


def _readers(rows, reads, generator):
    """An index that reads every one of ``rows`` rows ``reads`` times, in random order, and its
    inverse (the positions reading each row)."""
    index = torch.randperm(rows * reads, generator=generator) % rows
    return index, functional.gather_inverse(index, rows)


@pytest.mark.parametrize("sliced", [False, True])  # rows apart in a wider tensor's columns
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16])
@pytest.mark.parametrize(("rows", "channels", "reads"), [(300, 19, 4), (64, 77, 2), (5, 3, 1)])
def test_gather_sum_is_the_gather_and_sum_to_the_last_bit(
    ops, dtype, rows, channels, reads, sliced
):
    g = torch.Generator().manual_seed(rows)
    index, inverse = _readers(rows, reads, g)
    src = torch.randn(reads * rows, channels, generator=g).to(dtype)
    if sliced:
        wide = torch.randn(reads * rows, channels + 7, generator=g).to(dtype)
        src = wide[:, 5 : 5 + channels].copy_(src)
        assert not src.is_contiguous()
    got = ops.gather_sum(src, inverse, reads)
    want = src.index_select(0, inverse).view(reads, rows, channels).sum(0)
    assert got.dtype == dtype and torch.equal(got, want)
    # and it is the adjoint of the gather: each row receives exactly what its readers hold
    scatter = torch.zeros(rows, channels, dtype=torch.float64).index_add_(0, index, src.double())
    torch.testing.assert_close(
        got.double(),
        scatter,
        rtol=1e-2 if dtype == torch.bfloat16 else 1e-6,
        atol=1e-2 if dtype == torch.bfloat16 else 1e-6,
    )


def test_gather_sum_refuses_an_index_out_of_range(ops):
    src = torch.randn(8, 3)
    for dtype in (torch.float32, torch.float64):  # the vector path and the per-row loops
        for bad in (8, -1):
            with pytest.raises(RuntimeError, match="out of range"):
                ops.gather_sum(src.to(dtype), torch.tensor([0, 1, bad, 2]), 2)
    with pytest.raises(RuntimeError, match="multiple of reads"):
        ops.gather_sum(src, torch.tensor([0, 1, 2]), 2)


def test_the_gather_backward_runs_the_kernel_and_matches_the_reference(ops, monkeypatch):
    g = torch.Generator().manual_seed(0)
    index, inverse = _readers(50, 4, g)
    x = torch.randn(50, 19, generator=g, requires_grad=True)
    y = torch.randn(200, 19, generator=g)
    calls, original = [], kernels.gather_sum
    monkeypatch.setattr(
        kernels, "gather_sum", lambda *a: calls.append(backend.kernels) or original(*a)
    )
    grads = {}
    for mode in ("cpp", "torch"):
        with backend.switches(kernels=mode, gather_backward="gather"):
            (grads[mode],) = torch.autograd.grad(
                (functional.gather_rows(x, index, inverse) * y).sum(), x
            )
    assert calls == ["cpp", "torch"]  # the backward went through the sum on each path
    assert torch.equal(grads["cpp"], grads["torch"])  # the kernel against the composition


@pytest.mark.parametrize(("relu", "residual"), [(True, True), (True, False), (False, False)])
def test_batch_norm_kernel_does_not_depend_on_the_thread_count(
    ops, relu, residual, at_thread_counts
):
    g = torch.Generator().manual_seed(1)
    x = torch.randn(5000, 19, generator=g) * 3 + 1
    w, b = torch.rand(19, generator=g) + 0.5, torch.randn(19, generator=g)
    r = torch.randn(5000, 19, generator=g) if residual else None
    grad = torch.randn(5000, 19, generator=g)

    def run():
        y, mean, var, invstd = ops.batch_norm_act(x, w, b, r, 1e-5, relu)
        back = ops.batch_norm_act_backward(grad, x, y, mean, invstd, w, relu, residual)
        return [y, mean, var, *back]

    results = at_thread_counts(run)
    for a, b in zip(*results):
        assert torch.equal(a, b)
    # the residual's gradient is the gradient through the ReLU; none without a residual
    assert results[0][-1].numel() == (5000 * 19 if residual else 0)


# float32 and bfloat16 run vector code where the CPU has it (one flat sequence of values, the
# constants tiled to 16 rows); double runs the per-row loops: the one checks the other. The
# shapes: vector tails, several blocks of 256 rows and a partial one, channels below, at and beyond
# a vector.
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize(
    ("rows", "channels"), [(37, 19), (600, 5), (513, 16), (260, 77), (40, 154)]
)
@pytest.mark.parametrize(
    ("relu", "residual", "affine"), [(True, True, True), (False, False, False)]
)
def test_batch_norm_kernel_is_its_double(ops, dtype, rows, channels, relu, residual, affine):
    g = torch.Generator().manual_seed(rows + channels)
    x = torch.randn(rows, channels, generator=g) * 3 + 1
    w, b = (torch.rand(channels, generator=g) + 0.5, torch.randn(channels, generator=g))
    if not affine:
        w = b = None
    r = torch.randn(rows, channels, generator=g) if residual else None
    grad = torch.randn(rows, channels, generator=g)
    # the inputs as dtype holds them, so that the two runs differ by the computation only
    x, w, b, r, grad = [None if t is None else t.to(dtype).float() for t in (x, w, b, r, grad)]
    # bfloat16 stores its outputs to 8 bits: within 2^-8 of each (the statistics stay float32)
    tolerance = 1e-5 if dtype == torch.float32 else 1e-2
    # no upstream gradient where the sum sits on the ReLU's kink (its side is rounding's choice;
    # y there is within the tolerance of 0 on either side)
    cast = [None if t is None else t.double() for t in (x, w, b, r)]
    before_relu = ops.batch_norm_act(*cast, 1e-5, False)[0]
    on_kink = before_relu.abs() < tolerance * float(before_relu.abs().max())
    grad = grad.masked_fill(on_kink & relu, 0)

    def run(dtype):
        cast = [None if t is None else t.to(dtype) for t in (x, w, b, r, grad)]
        y, mean, var, invstd = ops.batch_norm_act(*cast[:4], 1e-5, relu)
        back = ops.batch_norm_act_backward(
            cast[4], cast[0], y, mean, invstd, cast[1], relu, residual
        )
        return [y, mean, var, *(t for t in back if t.numel())]

    for got, want in zip(run(dtype), run(torch.float64)):
        scale = tolerance if got.dim() == 2 else 1e-5
        assert got.shape == want.shape
        torch.testing.assert_close(got.double(), want, rtol=0, atol=scale * float(want.abs().max()))


def test_the_torch_switch_never_loads_the_kernels(monkeypatch):
    monkeypatch.setattr(kernels, "_state", {})
    monkeypatch.setattr(kernels, "_load", lambda: pytest.fail("the kernels were loaded"))
    with backend.switches(kernels="torch"):
        assert kernels.ops() is None and kernels.available(torch.zeros(2, 2)) is None
        x = torch.randn(30, 4, requires_grad=True)
        functional.batch_norm_act(x, None, None, 1e-5, relu=True)[0].sum().backward()


def test_a_failed_build_warns_once_under_auto_and_raises_under_cpp(monkeypatch):
    def broken():
        raise OSError("no C++ compiler\nc++: command not found")

    monkeypatch.setattr(kernels, "_state", {})
    monkeypatch.setattr(kernels, "_load", broken)
    with pytest.warns(RuntimeWarning, match="could not be built.*command not found"):
        assert kernels.ops() is None
    with backend.switches(kernels="auto"):
        assert kernels.ops() is None  # no second build, no second warning (filterwarnings: error)
    with backend.switches(kernels="cpp"), pytest.raises(RuntimeError, match="command not found"):
        kernels.ops()
    # the reference path still trains
    x = torch.randn(30, 4, requires_grad=True)
    functional.batch_norm_act(x, None, None, 1e-5, relu=True)[0].sum().backward()
    assert x.grad is not None


def test_the_kernels_take_only_cpu_tensors_of_their_dtypes():
    assert kernels.available(torch.zeros(2, 2, dtype=torch.float16)) is None
    assert kernels.available(torch.zeros(2, 2, dtype=torch.int64)) is None
    assert kernels.available(torch.zeros(2, 2, device="meta")) is None


def test_the_build_folder_follows_the_source(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path))
    first = kernels.build_directory()
    assert first.parent == tmp_path and first.name.startswith("sphgnn_cpu_")
    # ops.cpp, the three instruction sets' files, the AMX kernels and the autograd nodes
    assert len(kernels.SOURCES) == 6
    # kernels.h, simd.h, vec16.h and the kernels the instruction sets' files compile: hashed too
    assert len(kernels.HEADERS) == 5
    for name in ("SOURCES", "HEADERS"):
        for i, source in enumerate(getattr(kernels, name)):
            changed = tmp_path / f"changed{i}{source.suffix}"
            changed.write_text(source.read_text() + "\n// changed\n")
            files = list(getattr(kernels, name))
            files[i] = changed
            monkeypatch.setattr(kernels, name, tuple(files))
            assert kernels.build_directory() != first
            monkeypatch.undo()
            monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path))


def test_node_batch_norm_trains_through_the_kernels(ops, kernel_calls):
    bn = NodeBatchNorm(19)
    x = torch.randn(2, 40, 19, requires_grad=True)
    kernel_calls.clear()
    bn(x, residual=torch.randn(2, 40, 19), relu=True).sum().backward()
    assert kernel_calls == ["batch_norm_act", "batch_norm_act_backward"]
    assert x.grad is not None and bn.weight.grad is not None


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16])
def test_max_of_children_is_torch_max_with_its_gradient(ops, dtype):
    g = torch.Generator().manual_seed(4)
    x = torch.randn(3, 40, 19, generator=g).relu().to(dtype)  # ties: children all zero
    x[0, 5, 2] = x[0, 6, 2] = float("nan")  # two NaNs among a parent's children: the first wins
    x[0, 8, 3] = float("nan")  # a NaN as the first child
    x.requires_grad_()
    grad = torch.randn(3, 10, 19, generator=g).to(dtype)
    results = {}
    for mode in ("cpp", "torch"):
        with backend.switches(kernels=mode):
            y = functional.max_of_children(x)
            results[mode] = (y, *torch.autograd.grad(y, x, grad))
    for a, b in zip(results["cpp"], results["torch"]):
        assert torch.equal(a.nan_to_num(7.0), b.nan_to_num(7.0))
    assert torch.isnan(results["cpp"][0][0, 1, 2])  # the NaN propagates
    # one child of each parent takes the whole gradient
    taken = results["cpp"][1].unflatten(1, (10, 4)).ne(0).sum(2)
    assert int(taken.max()) <= 1


def test_mesh_pool_runs_the_kernel(ops, kernel_calls):
    from sphgnn.nn import MeshPool

    x = torch.randn(2, 80, 5, requires_grad=True)
    kernel_calls.clear()
    MeshPool("max")(x).sum().backward()
    assert kernel_calls == ["max_children", "max_children_backward"]
    assert x.grad.ne(0).sum() == 2 * 20 * 5  # one child per parent and channel


def test_the_environment_chooses_the_kernels_and_a_misspelt_choice_is_named(tmp_path):
    import subprocess
    import sys

    code = "from sphgnn import backend; print(backend.kernels)"
    env = {"SPHGNN_KERNELS": "torch", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "torch"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(backend, "kernels", "c++")
        with pytest.raises(ValueError, match="SPHGNN_KERNELS.*'c\\+\\+'"):
            kernels.ops()


def _every_kernel(generator):
    """Every kernel (float32 and bfloat16 where both are taken) on inputs with vector tails,
    several blocks and NaNs: name -> its outputs."""
    g = generator
    index, inverse = _readers(300, 4, g)
    src = torch.randn(1200, 37, generator=g)
    pooled = torch.randn(160, 21, generator=g).relu()
    pooled[3, 4] = float("nan")
    x, r = torch.randn(700, 19, generator=g) * 3 + 1, torch.randn(700, 19, generator=g)
    w, b, grad = (
        torch.rand(19, generator=g) + 0.5,
        torch.randn(19, generator=g),
        torch.randn(700, 19, generator=g),
    )
    ops = kernels.ops()
    out = {}
    for dtype in (torch.float32, torch.bfloat16):
        out[f"gather_sum {dtype}"] = [ops.gather_sum(src.to(dtype), inverse, 4)]
        values, which = ops.max_children(pooled.to(dtype))
        out[f"max_children {dtype}"] = [values, which, ops.max_children_backward(values, which)]
        y, mean, var, invstd = ops.batch_norm_act(x.to(dtype), w, b, r.to(dtype), 1e-5, True)
        back = ops.batch_norm_act_backward(
            grad.to(dtype), x.to(dtype), y, mean, invstd, w, True, True
        )
        out[f"batch_norm_act {dtype}"] = [y, mean, var, invstd, *back]
    if kernels.stencil_linear_ops(src) is not None:
        sindex, sinverse = _readers(300, 4, g)
        weight, sgrad = torch.randn(2 * 45, 4 * 37, generator=g), torch.randn(300, 45, generator=g)
        out["stencil_linear"] = [
            ops.stencil_linear(src[:300], sindex, weight, b.repeat(5)[:90], 2),
            ops.stencil_linear_backward_input(sgrad, sinverse, weight, 2, 300),
            ops.stencil_linear_backward_weight(sgrad, src[:300], sindex, 2),
        ]
    return out


def test_every_instruction_set_gives_the_same_bits(built):
    # the vector sets keep the same 16-lane layouts (vec16.h): AVX2 and AVX-512 sum the same
    # values in the same order. The scalar loops take gather_sum's and max_children's order too;
    # BatchNorm's flat sums are another order of the same sums there.
    runs = {}
    for isa in backend.KERNEL_ISAS[1:]:
        with backend.switches(kernel_isa=isa):
            if kernels.isa() == isa:
                runs[isa] = _every_kernel(torch.Generator().manual_seed(9))
    vector = [isa for isa in runs if isa != "scalar"]
    assert "scalar" in runs and all(set(runs["scalar"]) < set(runs[isa]) for isa in vector)
    for isa in runs:
        for name, outputs in runs[isa].items():
            want = runs[vector[0] if vector else "scalar"][name]
            exact = isa != "scalar" or not name.startswith("batch_norm")
            for a, b in zip(outputs, want, strict=True):
                if exact:
                    assert torch.equal(a.nan_to_num(7.0), b.nan_to_num(7.0)), (isa, name)
                else:
                    torch.testing.assert_close(a, b, rtol=1e-2, atol=1e-2)


def test_the_instruction_set_switch_reaches_the_kernels(built):
    ops = built
    widest = kernels.isa()
    with backend.switches(kernel_isa="scalar"):
        assert kernels.isa() == "scalar" and ops.kernel_isa() == "scalar"
        assert kernels.stencil_linear_ops(torch.zeros(1)) is None  # the fused product stands aside
        with pytest.raises(RuntimeError, match="needs a CPU with AVX2 and FMA or AVX-512F"):
            ops.stencil_linear(torch.randn(4, 3), torch.arange(8) % 4, torch.randn(4, 12), None, 2)
        x = torch.randn(30, 4, requires_grad=True)  # the other kernels run their scalar loops
        functional.batch_norm_act(x, None, None, 1e-5, relu=True)[0].sum().backward()
    with backend.switches(kernel_isa="avx2"):
        assert kernels.isa() in ("avx2", "scalar")
        assert kernels.stencil_linear_amx_ops(torch.zeros(1)) is None  # AMX needs AVX-512
    assert kernels.isa() == widest == ops.kernel_isa()  # and back
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(backend, "kernel_isa", "sse")
        with pytest.raises(ValueError, match="kernel_isa.*'sse'"):
            kernels.ops()
    with pytest.raises(RuntimeError, match="limit_isa takes"):
        ops.limit_isa("sse")
