"""The fused stencil product (sphgnn.nn.functional.stencil_linear, the C++ kernel of
sphgnn/csrc/stencil_linear_impl.h) against its reference, the gather then the product per class,
on each vector instruction set the CPU runs (AVX-512F, AVX2): values and gradients, the adjoint
identity, thread-count independence, and the conditions under which a mesh convolution takes
it."""

import pytest
import torch

from sphgnn import backend
from sphgnn.graph import sphere_graph
from sphgnn.nn import GroupedLayout, MeshConv, OrientedMeshConv, SubdivNetConv, functional, kernels


@pytest.fixture
def ops(vector_isa):
    return kernels.stencil_linear_ops(torch.zeros(1))  # each vector set (vector_isa skips the rest)


def _stencil(rows, sources, generator):
    """An index of ``rows`` stencils (a row's own source first when ``rows == sources``) that
    reads each of ``sources`` rows equally often, and its inverse."""
    own = torch.arange(rows) % sources
    others = torch.randperm(3 * rows, generator=generator) % sources
    index = torch.cat([own.view(-1, 1), others.view(rows, 3)], 1).reshape(-1)
    return index, functional.gather_inverse(index, sources)


def _reference(x, index, weight, bias, classes):
    """The product in float64: gather, then each class block by its weights."""
    h = x.double().index_select(0, index).view(classes, -1, weight.size(1))
    w = weight.double().view(classes, -1, weight.size(1))
    out = torch.bmm(h, w.transpose(1, 2))
    if bias is not None:
        out = out + bias.double().view(classes, 1, -1)
    return out.reshape(-1, w.size(1))


# (rows, sources, in channels, out channels, classes): register tiles of 1 to 4 vectors, slices
# beyond 64 channels in and out, tails of every tile, one class and two, sources read 4 or 8 times
SHAPES = [
    (96, 96, 19, 19, 2),
    (50, 50, 3, 5, 1),
    (64, 64, 38, 77, 2),
    (40, 40, 70, 33, 2),
    (30, 30, 17, 64, 1),
    (52, 26, 12, 10, 2),
]


@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize(("rows", "sources", "cin", "cout", "classes"), SHAPES)
def test_the_kernel_is_the_gather_and_product(ops, rows, sources, cin, cout, classes, bias):
    g = torch.Generator().manual_seed(rows + cin)
    index, inverse = _stencil(rows, sources, g)
    x = torch.randn(sources, cin, generator=g, requires_grad=True)
    weight = torch.randn(classes * cout, 4 * cin, generator=g, requires_grad=True)
    b = torch.randn(classes * cout, generator=g, requires_grad=True) if bias else None
    grad = torch.randn(rows, cout, generator=g)
    with backend.switches(stencil_linear="fused"):
        assert functional.fuses_stencil_linear(x, weight, b, inverse, rows)
        y = functional.stencil_linear(x, index, inverse, weight, b, classes)
    inputs = [x, weight] + ([b] if bias else [])
    got = torch.autograd.grad(y, inputs, grad)
    want_y = _reference(x, index, weight, b, classes)
    want = torch.autograd.grad(want_y, inputs, grad.double())
    scale = want_y.abs().max()
    torch.testing.assert_close(y.double() / scale, want_y / scale, rtol=0, atol=1e-6)
    for a, r in zip(got, want):  # the reference's gradients: float64 sums, stored in float32
        a, r = a.double(), r.double()
        torch.testing.assert_close(a / r.abs().max(), r / r.abs().max(), rtol=0, atol=1e-6)


def test_the_input_gradient_is_the_adjoint_of_the_product(ops):
    # y = A x is linear in x: <A x, g> = <x, A^T g> for the kernel's forward and backward
    g = torch.Generator().manual_seed(1)
    index, inverse = _stencil(200, 200, g)
    x, grad = torch.randn(200, 24, generator=g), torch.randn(200, 40, generator=g)
    weight = torch.randn(80, 96, generator=g)
    lhs = (ops.stencil_linear(x, index, weight, None, 2).double() * grad.double()).sum()
    back = ops.stencil_linear_backward_input(grad, inverse, weight, 2, 200)
    rhs = (x.double() * back.double()).sum()
    assert abs(float(lhs - rhs)) <= 1e-5 * float(lhs.abs() + rhs.abs())
    # and the weight gradient is the adjoint in the weights: <W h, g> = <W, g^T h>
    gw = ops.stencil_linear_backward_weight(grad, x, index, 2)
    assert abs(float(lhs - (weight.double() * gw.double()).sum())) <= 1e-5 * float(lhs.abs())


def test_the_kernel_does_not_depend_on_the_thread_count(ops, at_thread_counts):
    g = torch.Generator().manual_seed(2)
    index, inverse = _stencil(3000, 3000, g)
    x, grad = torch.randn(3000, 19, generator=g), torch.randn(3000, 19, generator=g)
    weight = torch.randn(38, 76, generator=g)
    results = at_thread_counts(
        lambda: (
            ops.stencil_linear(x, index, weight, None, 2),
            ops.stencil_linear_backward_input(grad, inverse, weight, 2, 3000),
            ops.stencil_linear_backward_weight(grad, x, index, 2),
        )
    )
    for a, b in zip(*results):
        assert torch.equal(a, b)


def test_the_kernel_refuses_what_it_cannot_read(ops):
    x, weight = torch.randn(8, 3), torch.randn(4, 12)
    with pytest.raises(RuntimeError, match="out of range"):
        ops.stencil_linear(x, torch.tensor([0, 1, 2, 8, 0, 1, 2, 3]), weight, None, 2)
    with pytest.raises(RuntimeError, match="float32"):
        ops.stencil_linear(x.double(), torch.arange(8), weight.double(), None, 2)
    with pytest.raises(RuntimeError, match=r"\[G N, 4 C\]"):
        ops.stencil_linear(x, torch.arange(8), torch.randn(4, 10), None, 2)
    with pytest.raises(RuntimeError, match="out of range"):
        ops.stencil_linear_backward_input(
            torch.randn(2, 2), torch.tensor([0, 1, 9, 3, 4, 5, 6, 7]), weight, 2, 8
        )
    for bad in (-1, 8):  # below and beyond the rows, in the second class's stencil
        with pytest.raises(RuntimeError, match="out of range"):
            ops.stencil_linear_backward_weight(
                torch.randn(2, 2), x, torch.tensor([0, 1, 2, 3, 4, 5, bad, 7]), 2
            )


def _layer(kind, cin=19, cout=19):
    torch.manual_seed(0)
    return {"oriented": OrientedMeshConv, "mesh": MeshConv, "subdivnet": SubdivNetConv}[kind](
        cin, cout
    )


def _layout_run(conv, level=3, batch=2, channels=19):
    graph = sphere_graph(level)
    layout = GroupedLayout(graph.nbr, graph.orientation if conv.num_orientations > 1 else None)
    x = torch.randn(batch * graph.nbr.size(0), channels, generator=torch.Generator().manual_seed(5))
    return x.requires_grad_(), layout.stencil(batch)


@pytest.mark.parametrize("kind", ["oriented", "mesh"])
def test_a_layout_convolution_trains_through_the_kernel(ops, kind, kernel_calls):
    conv = _layer(kind)
    x, stencil = _layout_run(conv)
    grad = torch.randn(x.size(0), 19, generator=torch.Generator().manual_seed(6))
    results = {}
    for mode in ("fused", "composed"):
        kernel_calls.clear()
        with backend.switches(stencil_linear=mode):
            y = conv(x, stencil=stencil)
            results[mode] = (y, *torch.autograd.grad(y, [x, *conv.parameters()], grad))
        fused = [c for c in kernel_calls if c.startswith("stencil_linear")]
        assert fused == (
            ["stencil_linear", "stencil_linear_backward_input", "stencil_linear_backward_weight"]
            if mode == "fused"
            else []
        )
    for a, b in zip(results["fused"], results["composed"]):  # float32 sums in other orders:
        scale = b.abs().max()  # within 1e-5 of the largest (an entry that cancels loses digits)
        torch.testing.assert_close(a / scale, b / scale, rtol=0, atol=1e-5)


@pytest.mark.parametrize("without_amx", ["switched off", "a CPU without it"])
def test_under_autocast_a_narrow_layer_takes_the_kernel_in_fp32(
    ops, monkeypatch, kernel_calls, without_amx
):
    # without the AMX kernels: a bf16 input (as autocast's previous layer leaves it) is computed
    # in fp32, exactly the fp32 kernel on that input, and x's gradient handed back in bf16
    amx = without_amx != "switched off"
    if amx:
        monkeypatch.setattr(kernels, "stencil_linear_amx_ops", lambda *t: None)
    conv = _layer("oriented")
    x, stencil = _layout_run(conv)
    xb = x.detach().bfloat16().requires_grad_()
    grad = torch.randn(x.size(0), 19, generator=torch.Generator().manual_seed(6))
    kernel_calls.clear()
    with backend.switches(kernel_stencil_linear_amx=amx), torch.autocast("cpu", torch.bfloat16):
        y = conv(xb, stencil=stencil)
    (gx,) = torch.autograd.grad(y, xb, grad)
    assert [c for c in kernel_calls if c.startswith("stencil_linear")] == [
        "stencil_linear",
        "stencil_linear_backward_input",  # x's gradient only: the weights' is not asked for
    ]
    assert y.dtype == torch.float32 and gx.dtype == torch.bfloat16
    x32 = xb.detach().float().requires_grad_()
    want = conv(x32, stencil=stencil)
    (want_gx,) = torch.autograd.grad(want, x32, grad)
    assert torch.equal(y, want)
    assert torch.equal(gx, want_gx.bfloat16())


def test_the_kernels_node_computes_the_gradients_asked_for_only(ops, kernel_calls):
    conv = _layer("oriented")
    x, stencil = _layout_run(conv)
    grad = torch.randn(x.size(0), 19, generator=torch.Generator().manual_seed(6))
    with backend.switches(stencil_linear="fused"):
        y = conv(x, stencil=stencil)
        assert "CppNode<sphgnn::StencilLinear>" in y.grad_fn.name()
        asked = {"x": [x], "weights": [conv.lin.weight], "bias": [conv.lin.bias]}
        got = {}
        for name, inputs in asked.items():
            kernel_calls.clear()
            got[name] = torch.autograd.grad(y, inputs, grad, retain_graph=True)
            got[name + " calls"] = list(kernel_calls)
        both = torch.autograd.grad(y, [x, conv.lin.weight, conv.lin.bias], grad)
    assert got["x calls"] == ["stencil_linear_backward_input"]
    assert got["weights calls"] == ["stencil_linear_backward_weight"]
    assert got["bias calls"] == []  # the bias's gradient: the sum of grad's rows per class
    for name, want in zip(("x", "weights", "bias"), both):
        assert torch.equal(got[name][0], want)
    per_class = grad.view(conv.num_orientations, -1, 19).sum(1).view(-1)
    assert torch.equal(got["bias"][0], per_class)
    # the node differentiates once (as once_differentiable): where its backward is recorded, a
    # second derivative through it raises, alone or beside a term that has one
    with backend.switches(stencil_linear="fused"):
        y = conv(x, stencil=stencil)
    loss = y.square().sum()  # its gradient 2 y reaches x again through the node
    (gx,) = torch.autograd.grad(loss, x, create_graph=True)
    for penalty in (gx.square().sum(), gx.sum() + y.sum()):
        with pytest.raises(RuntimeError, match="stencil_linear's backward runs once"):
            torch.autograd.grad(penalty, x, retain_graph=True)
    (plain,) = torch.autograd.grad(loss, x)  # without create_graph: as before
    assert not plain.requires_grad and torch.equal(plain, gx.detach())


def test_the_kernels_node_without_an_inverse_trains_the_weights(ops, kernel_calls):
    # x needs no gradient, so no inverse: the node's weight and bias are its 3rd and 4th inputs
    conv = _layer("oriented")
    x, stencil = _layout_run(conv)
    x = x.detach()
    grad = torch.randn(x.size(0), 19, generator=torch.Generator().manual_seed(6))
    params = [conv.lin.weight, conv.lin.bias]
    got, want = {}, {}
    for mode, out in (("fused", got), ("composed", want)):
        with backend.switches(stencil_linear=mode):
            y = functional.stencil_linear(x, stencil.index, None, *params, conv.num_orientations)
            out["both"] = torch.autograd.grad(y, params, grad, retain_graph=True)
            kernel_calls.clear()
            out["bias"] = torch.autograd.grad(y, params[1], grad)
            out["bias calls"] = list(kernel_calls)
    assert got["bias calls"] == []  # no weight gradient computed for the bias alone
    for a, b in zip(got["both"] + got["bias"], want["both"] + want["bias"]):
        scale = b.abs().max()  # float32 sums in other orders, as above
        torch.testing.assert_close(a / scale, b / scale, rtol=0, atol=1e-5)


def test_inference_takes_the_kernel_and_agrees_with_the_chunks(ops, kernel_calls):
    conv = _layer("oriented")
    x, stencil = _layout_run(conv, level=4)
    kernel_calls.clear()
    with torch.no_grad(), backend.switches(chunk_rows=256):
        with backend.switches(stencil_linear="fused"):
            fused = conv(x, stencil=stencil)
        assert kernel_calls == ["stencil_linear"]  # the kernel, not the chunks
        with backend.switches(stencil_linear="composed"):
            chunked = conv(x, stencil=stencil)
    torch.testing.assert_close(fused, chunked, rtol=1e-5, atol=1e-5)


def test_what_the_kernel_is_not_taken_for(ops, kernel_calls):
    x, stencil = _layout_run(_layer("oriented"), level=3)
    weight, bias = torch.randn(38, 76), torch.randn(38)
    fuses = functional.fuses_stencil_linear
    with backend.switches(stencil_linear="fused"):
        assert fuses(x, weight, bias, stencil.inverse, 2)
        assert not fuses(x.double(), weight.double(), None, stencil.inverse, 2)
        assert not fuses(x, weight, bias, None, 2)  # x needs a gradient, no inverse
        with torch.no_grad():
            assert fuses(x, weight, bias, None, 2)  # without autograd no inverse is needed
        amx = backend.switches(kernel_stencil_linear_amx=False)  # CPUs without AMX
        with amx, torch.autocast("cpu", dtype=torch.bfloat16):  # narrow layers, x in any dtype
            assert fuses(x, weight, bias, stencil.inverse, 2)
            assert fuses(x.bfloat16(), weight, bias, stencil.inverse, 2)
            assert not fuses(x, torch.randn(260, 76), None, stencil.inverse, 2)  # 130 outputs
            with backend.switches(kernel_stencil_linear_autocast_max_channels=0):
                assert not fuses(x, weight, bias, stencil.inverse, 2)
            with torch.no_grad():  # inference: the bf16 product at every width
                assert not fuses(x, weight, bias, None, 2)
        assert not fuses(x.bfloat16(), weight, bias, stencil.inverse, 2)  # bf16 outside autocast
        assert fuses(x, torch.randn(260, 76), None, stencil.inverse, 2)  # any width
    with backend.switches(stencil_linear="composed"):
        assert not fuses(x, weight, bias, stencil.inverse, 2)
    with backend.switches(stencil_linear="auto", kernel_stencil_linear_max_channels=19):
        assert fuses(x, weight, bias, stencil.inverse, 2)  # 19 channels in and out of each class
        assert not fuses(x, weight, bias, stencil.inverse, 1)  # one class of 38 outputs
        assert not fuses(x, torch.randn(40, 76), None, stencil.inverse, 2)
    with pytest.MonkeyPatch.context() as mp:  # set as an attribute, not by switches()
        mp.setattr(backend, "stencil_linear", "fast")
        with pytest.raises(ValueError, match="stencil_linear.*'fast'"):
            fuses(x, weight, bias, stencil.inverse, 2)
    # fused_stencil_linear: the kernel's product where fuses holds, else None (no fallback)
    operands = (x, stencil.index, stencil.inverse, weight, bias, 2)
    with backend.switches(stencil_linear="composed"):
        assert functional.fused_stencil_linear(*operands) is None
        want = functional.stencil_linear(*operands)
    kernel_calls.clear()
    with backend.switches(stencil_linear="fused"):
        got = functional.fused_stencil_linear(*operands)
    assert "stencil_linear" in kernel_calls
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_only_a_concatenating_combine_is_fused(ops, kernel_calls):
    calls = kernel_calls

    class Doubled(OrientedMeshConv):  # overrides combine: its stencils must be gathered
        def combine(self, stencil):
            return 2 * stencil.flatten(-2)

    with backend.switches(stencil_linear="fused"):
        for conv in (_layer("subdivnet"), Doubled(19, 19)):
            x, stencil = _layout_run(conv)
            conv(x, stencil=stencil)
        assert calls == []
        plain = _layer("oriented")
        x, stencil = _layout_run(plain)
        doubled = Doubled(19, 19)
        doubled.load_state_dict(plain.state_dict())
        torch.testing.assert_close(
            doubled(x, stencil=stencil),
            2 * plain(x, stencil=stencil)
            - plain.lin.bias.view(2, 1, -1).expand(2, x.size(0) // 2, -1).reshape(x.size(0), -1),
        )


def test_the_flop_counter_counts_the_kernel_as_the_products_it_replaces(ops):
    from torch.utils.flop_counter import FlopCounterMode

    conv = _layer("oriented")
    x, stencil = _layout_run(conv)
    counts = {}
    for mode in ("fused", "composed"):
        with backend.switches(stencil_linear=mode), FlopCounterMode(display=False) as counter:
            conv(x, stencil=stencil).sum().backward()
        counts[mode] = counter.get_total_flops()
    rows = x.size(0)
    assert counts["fused"] == counts["composed"] == 3 * 2 * rows * 76 * 19
    # under inference mode the counter sees the autograd node's operator itself (no autograd
    # key), under no_grad the product it calls: the forward's FLOPs either way
    for context in (torch.inference_mode, torch.no_grad):
        with context(), FlopCounterMode(display=False) as counter:
            conv(x.detach(), stencil=stencil)
        assert counter.get_total_flops() == 2 * rows * 76 * 19, context


def test_the_shipped_path_check_covers_the_kernel(ops):
    from torch.utils._python_dispatch import TorchDispatchMode

    from sphgnn.testing import assert_paths_agree

    assert_paths_agree(OrientedMeshConv(5, 3), sphere_graph(2))

    class Broken(TorchDispatchMode):  # the kernels, but the weight gradient lost
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            out = func(*args, **(kwargs or {}))
            if func is ops.stencil_linear_backward_weight.default:
                return torch.zeros_like(out)
            return out

    with Broken(), pytest.raises(AssertionError, match="fused GroupedLayout path .* gradient"):
        assert_paths_agree(OrientedMeshConv(5, 3), sphere_graph(2))


# ---------------------------------------------------------------- bf16 on AMX tiles


@pytest.fixture
def amx(ops):
    if kernels.stencil_linear_amx_ops(torch.zeros(1)) is None:
        pytest.skip("the AMX kernels do not run here (no AMX-BF16, or its tile state refused)")
    return ops


def _integers(shape, low, high, generator, scale=1.0):
    """Small integers (times ``scale``): every product and sum is exact in bf16 and fp32."""
    return torch.randint(low, high + 1, shape, generator=generator).float() * scale


# the fp32 shapes, and one class with an odd count of rows (a last pair of one row), and rows
# per class beyond the weight gradient's block of 256 (three blocks, the last one partial)
AMX_SHAPES = SHAPES + [(97, 97, 19, 19, 1), (1030, 1030, 19, 19, 2), (600, 600, 7, 33, 1)]


@pytest.mark.parametrize(("rows", "sources", "cin", "cout", "classes"), AMX_SHAPES)
def test_the_amx_kernels_sum_exactly(amx, rows, sources, cin, cout, classes):
    # on small integers the bf16 operands and every float32 sum are exact: equality with the
    # float64 reference, forward and weight gradient
    g = torch.Generator().manual_seed(rows + cin)
    index, _ = _stencil(rows, sources, g)
    x = _integers((sources, cin), -3, 3, g)
    weight = _integers((classes * cout, 4 * cin), -4, 4, g, 0.25)
    bias = _integers((classes * cout,), -4, 4, g)
    grad = _integers((rows, cout), -3, 3, g)
    y = amx.stencil_linear_amx(x.bfloat16(), index, weight, bias, classes)
    assert y.dtype == torch.float32
    assert torch.equal(y.double(), _reference(x, index, weight, bias, classes))
    w = weight.double().requires_grad_()
    (want,) = torch.autograd.grad(_reference(x, index, w, None, classes), w, grad.double())
    got = amx.stencil_linear_amx_backward_weight(grad, x.bfloat16(), index, classes)
    assert got.dtype == torch.float32 and torch.equal(got.double(), want)


def test_the_amx_kernels_round_only_the_products_operands(amx, at_thread_counts):
    # the fp32 kernels on the same operands rounded to bf16: the same sums in another order
    g = torch.Generator().manual_seed(3)
    index, _ = _stencil(3000, 3000, g)
    x, grad = torch.randn(3000, 38, generator=g), torch.randn(3000, 19, generator=g)
    weight, bias = torch.randn(38, 152, generator=g) / 8, torch.randn(38, generator=g)
    xb, rounded = x.bfloat16(), weight.bfloat16().float()
    y = amx.stencil_linear_amx(xb, index, weight, bias, 2)
    want = amx.stencil_linear(xb.float(), index, rounded, bias, 2)
    torch.testing.assert_close(y, want, rtol=1e-5, atol=1e-5)
    gw = amx.stencil_linear_amx_backward_weight(grad, xb, index, 2)
    want_gw = amx.stencil_linear_backward_weight(grad.bfloat16().float(), xb.float(), index, 2)
    torch.testing.assert_close(gw, want_gw, rtol=1e-5, atol=1e-4)
    results = at_thread_counts(
        lambda: (
            amx.stencil_linear_amx(xb, index, weight, bias, 2),
            amx.stencil_linear_amx_backward_weight(grad, xb, index, 2),
        )
    )
    for a, b in zip(*results):
        assert torch.equal(a, b)


def test_the_amx_kernels_refuse_what_they_cannot_read(amx):
    x, weight = torch.randn(8, 3).bfloat16(), torch.randn(4, 12)
    with pytest.raises(RuntimeError, match="out of range"):
        amx.stencil_linear_amx(x, torch.tensor([0, 1, 2, 8, 0, 1, 2, 3]), weight, None, 2)
    with pytest.raises(RuntimeError, match="bfloat16"):
        amx.stencil_linear_amx(x.float(), torch.arange(8), weight, None, 2)
    with pytest.raises(RuntimeError, match=r"float32 \[G N, 4 C\]"):
        amx.stencil_linear_amx(x, torch.arange(8), weight.bfloat16(), None, 2)
    with pytest.raises(RuntimeError, match="grad must be a float32"):
        amx.stencil_linear_amx_backward_weight(torch.randn(2, 2).bfloat16(), x, torch.arange(8), 2)
    for bad in (-1, 8):
        with pytest.raises(RuntimeError, match="out of range"):
            amx.stencil_linear_amx_backward_weight(
                torch.randn(2, 2), x, torch.tensor([0, 1, 2, 3, 4, 5, bad, 7]), 2
            )


@pytest.mark.parametrize("training", [True, False])
def test_under_bf16_autocast_a_layer_takes_the_amx_kernels(amx, kernel_calls, training):
    # the products in bf16, the features and x's gradient in fp32
    conv = _layer("oriented")
    x, stencil = _layout_run(conv)
    x = x.detach().requires_grad_(training)
    grad = torch.randn(x.size(0), 19, generator=torch.Generator().manual_seed(6))
    calls = kernel_calls
    calls.clear()
    with torch.autocast("cpu", dtype=torch.bfloat16), torch.set_grad_enabled(training):
        y = conv(x, stencil=stencil)
    assert y.dtype == torch.float32
    if not training:
        assert calls == ["stencil_linear_amx"]
        return
    got = torch.autograd.grad(y, [x, *conv.parameters()], grad)
    assert calls == [
        "stencil_linear_amx",
        "stencil_linear_backward_input",
        "stencil_linear_amx_backward_weight",
    ]
    assert all(t.dtype == torch.float32 for t in got)
    # against the same layer on fp32 operands rounded to bf16: the fp32 kernels
    rounded = _layer("oriented")
    with torch.no_grad():
        rounded.lin.weight.copy_(conv.lin.weight.bfloat16())
    xr = x.detach().bfloat16().float().requires_grad_()
    want_y = rounded(xr, stencil=stencil)
    torch.testing.assert_close(y, want_y, rtol=1e-5, atol=1e-5)
    (want_gx,) = torch.autograd.grad(want_y, xr, grad)
    (exact_gx,) = torch.autograd.grad(conv(x, stencil=stencil), x, grad)
    torch.testing.assert_close(got[0], exact_gx, rtol=1e-5, atol=1e-5)  # the fp32 kernel: exact
    assert not torch.equal(want_gx, exact_gx)  # (rounding the weights would have shown)


def test_under_bf16_autocast_wider_layers_take_the_bf16_product(amx, kernel_calls):
    conv = _layer("oriented")  # 19 channels in and out
    x, stencil = _layout_run(conv)
    calls = kernel_calls
    calls.clear()
    limit = backend.switches(kernel_stencil_linear_autocast_max_channels=18)
    with limit, torch.autocast("cpu", dtype=torch.bfloat16):
        y = conv(x, stencil=stencil)
    assert calls == [] and y.dtype == torch.bfloat16
