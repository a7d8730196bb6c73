"""The fused BatchNorm (+ residual, + ReLU) against the PyTorch expression it replaces."""

import pytest
import torch
import torch.nn.functional as F

from sphgnn import backend
from sphgnn.nn import NodeBatchNorm, functional, kernels
from sphgnn.nn.blocks import recomputation
from sphgnn.nn.functional import batch_norm_act


@pytest.fixture(params=["torch", "cpp"])
def path(request):
    """Each test below on both paths: the PyTorch composition and the C++ kernel."""
    if request.param == "cpp" and kernels.ops() is None:
        pytest.skip("the C++ kernels could not be built here")
    with backend.switches(kernels=request.param):
        yield request.param


def _reference(x, weight, bias, residual, relu, eps=1e-5):
    y = F.batch_norm(x, None, None, weight, bias, training=True, eps=eps)
    if residual is not None:
        y = y + residual
    return torch.relu(y) if relu else y


def test_fold_keeps_rows_whole_and_widens_narrow_features():
    assert functional._fold(20480, 19) == 16  # 304 values a folded row
    assert functional._fold(20480, 300) == 1  # wide enough already
    assert functional._fold(37, 5) == 1  # an odd row count folds nothing
    assert functional._fold(12, 19) == 4  # a power of two that divides the rows


@pytest.mark.parametrize("rows", [37, 96, 20480])  # fold 1, 8 and 16
@pytest.mark.parametrize(("residual", "relu"), [(False, True), (True, True), (True, False)])
def test_batch_norm_act_equals_batch_norm_residual_and_relu(rows, residual, relu, path):
    torch.manual_seed(0)
    channels = 19
    x = (torch.randn(rows, channels) * 3 + 2).requires_grad_()
    weight = torch.rand(channels).add_(0.5).requires_grad_()
    bias = torch.randn(channels).requires_grad_()
    r = torch.randn(rows, channels).requires_grad_() if residual else None
    leaves = [t for t in (x, weight, bias, r) if t is not None]

    y, mean, var = batch_norm_act(x, weight, bias, 1e-5, r, relu)
    expected = _reference(x, weight, bias, r, relu)
    # no upstream gradient where the sum sits on the ReLU's kink (its side is rounding's choice)
    kink = _reference(x, weight, bias, r, False).abs() < 1e-4
    grad = torch.randn(rows, channels).masked_fill_(kink & relu, 0)
    assert y.shape == x.shape and mean.shape == var.shape == (channels,)
    torch.testing.assert_close(y, expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(mean, x.detach().mean(0))
    torch.testing.assert_close(var, x.detach().var(0, unbiased=False))
    got = torch.autograd.grad(y, leaves, grad)
    want = torch.autograd.grad(expected, leaves, grad)
    for a, b in zip(got, want):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4 * float(b.abs().max()))


def test_batch_norm_act_gradients_are_exact_in_double(path):
    torch.manual_seed(2)
    x = torch.randn(24, 5, dtype=torch.double, requires_grad=True)  # fold 4
    weight = torch.rand(5, dtype=torch.double).add_(0.5).requires_grad_()
    bias = torch.randn(5, dtype=torch.double, requires_grad=True)
    r = torch.randn(24, 5, dtype=torch.double, requires_grad=True)
    for relu in (False, True):

        def fn(*t, relu=relu):
            return batch_norm_act(t[0], t[1], t[2], 1e-5, t[3], relu)[0]

        assert torch.autograd.gradcheck(fn, (x, weight, bias, r))
    # without affine weights: gamma 1, beta 0
    y = batch_norm_act(x, None, None, 1e-5)[0]
    torch.testing.assert_close(y, _reference(x, None, None, None, False))
    assert torch.autograd.gradcheck(lambda t: batch_norm_act(t, None, None, 1e-5)[0], (x,))


def test_bf16_features_are_normalised_in_fp32(path):
    torch.manual_seed(3)
    x = (torch.randn(256, 19) * 4 + 3).bfloat16().requires_grad_()
    weight = torch.rand(19).add_(0.5).requires_grad_()
    y, mean, _ = batch_norm_act(x, weight, None, 1e-5, relu=True)
    assert y.dtype == torch.bfloat16 and mean.dtype == torch.float32
    expected = _reference(x.float(), weight, None, None, True)
    torch.testing.assert_close(y.float(), expected, rtol=1e-2, atol=2e-2)
    y.float().sum().backward()
    assert x.grad.dtype == torch.bfloat16 and weight.grad.dtype == torch.float32


def _module_run(mode, channels=19, rows=64, momentum=0.1, affine=True, relu=True, residual=True):
    """Two training steps and an eval of a NodeBatchNorm under ``sphgnn.backend.batch_norm``."""
    torch.manual_seed(4)
    bn = NodeBatchNorm(channels, momentum=momentum, affine=affine)
    if affine:
        with torch.no_grad():
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.uniform_(-0.5, 0.5)
    results = []
    with backend.switches(batch_norm=mode):
        for step in range(2):
            x = (torch.randn(2, rows // 2, channels) * (step + 1) + step).requires_grad_()
            r = torch.randn(2, rows // 2, channels) if residual else None
            y = bn(x, r, relu)
            y.backward(torch.randn_like(y))
            results += [y, x.grad]
        results += [bn.running_mean, bn.running_var, bn.num_batches_tracked]
        if affine:
            results += [bn.weight.grad, bn.bias.grad]
        bn.eval()
        results.append(bn(torch.randn(3, 5, channels), relu=relu))
    return results, y


@pytest.mark.parametrize(
    "options",
    [{}, {"momentum": None}, {"affine": False}, {"relu": False, "residual": False}],
)
def test_node_batch_norm_fused_equals_native_and_runs_on_narrow_cpu_features(options):
    native, y_native = _module_run("native", **options)
    fused, y_fused = _module_run("auto", **options)
    for a, b in zip(fused, native):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)

    def fused_node(y):  # whether the autograd graph holds batch_norm_act's node (C++ or not)
        seen, stack = set(), [y.grad_fn]
        while stack:
            fn = stack.pop()
            if fn is not None and fn.name() not in seen:
                seen.add(fn.name())
                stack.extend(f for f, _ in fn.next_functions)
        return any("BatchNormAct" in name for name in seen)

    assert fused_node(y_fused)
    assert not fused_node(y_native)
    # auto keeps native BatchNorm for wide features: the limit of the path that runs
    with backend.switches(kernels="torch"):
        _, reference = _module_run("auto")
        assert fused_node(reference)  # the reference node
        _, wide = _module_run("auto", channels=backend.batch_norm_max_channels)
        assert not fused_node(wide)
    if kernels.ops() is not None:
        assert "CppNode<sphgnn::BatchNormAct>" in y_fused.grad_fn.next_functions[0][0].name()
        _, kernel_wide = _module_run("auto", channels=backend.batch_norm_max_channels)
        assert fused_node(kernel_wide)  # the kernels' limit is wider
        _, wider = _module_run("auto", channels=backend.kernel_batch_norm_max_channels)
        assert not fused_node(wider)


@pytest.mark.parametrize("mode", ["native", "auto"])
def test_node_batch_norm_makes_no_view_of_rows(mode):
    # [rows, C] features go in and come out as they are (no view: a view's gradient is a view,
    # which autograd cannot accumulate another gradient into in place); [..., N, C] keep shape
    bn = NodeBatchNorm(19).train()
    flat = torch.randn(64, 19, requires_grad=True)
    with backend.switches(batch_norm=mode):
        y = bn(flat, residual=torch.randn(64, 19), relu=True)
        batched = bn(flat.view(4, 16, 19))
    assert not y._is_view() and y.grad_fn is not None
    assert "View" not in type(y.grad_fn).__name__
    assert batched.shape == (4, 16, 19)


@pytest.mark.parametrize("momentum", [0.1, None])
def test_running_statistics_follow_batch_norm1d_on_both_paths(path, momentum):
    # the update inside batch_norm_act (C++ node or PyTorch path) against BatchNorm1d's own
    ours, torchs = NodeBatchNorm(19, momentum=momentum), torch.nn.BatchNorm1d(19, momentum=momentum)
    g = torch.Generator().manual_seed(2)
    with backend.switches(batch_norm="fused"):
        for step in range(3):
            x = torch.randn(50, 19, generator=g) * (step + 1) + step
            ours(x, relu=True)
            torchs(x)
    for name in ("running_mean", "running_var", "num_batches_tracked"):
        torch.testing.assert_close(getattr(ours, name), getattr(torchs, name), rtol=1e-5, atol=1e-6)
    assert int(ours.num_batches_tracked) == 3


def test_batch_norm_act_without_autograd_and_under_inference_mode(path):
    x, w, b = torch.randn(40, 19) + 1, torch.rand(19) + 0.5, torch.randn(19)
    with torch.no_grad():
        want = batch_norm_act(x, w, b, 1e-5, relu=True)
    with torch.inference_mode():
        got = batch_norm_act(x, w, b, 1e-5, relu=True)
    for a, c in zip(got, want):
        assert torch.equal(a, c)
    torch.testing.assert_close(want[0], _reference(x, w, b, None, True), rtol=1e-5, atol=1e-5)


def test_a_second_derivative_runs_in_pytorch_and_raises_through_the_kernels(path):
    x = torch.randn(40, 19, requires_grad=True)
    y, _, _ = batch_norm_act(x, None, None, 1e-5, relu=True)
    w = torch.randn(40, 19)
    (gx,) = torch.autograd.grad((w * y.square()).sum(), x, create_graph=True)
    if path == "cpp":
        with pytest.raises(RuntimeError, match="batch_norm_act's backward runs once"):
            torch.autograd.grad(gx.square().sum(), x)
    else:  # the reference's backward is PyTorch operations: differentiable again
        (second,) = torch.autograd.grad(gx.square().sum(), x)
        assert second.abs().sum() > 0


def test_a_recomputation_leaves_the_running_statistics_alone():
    bn = NodeBatchNorm(7)
    x = torch.randn(40, 7) + 3
    with backend.switches(batch_norm="fused"):
        bn(x)
        state = [t.clone() for t in (bn.running_mean, bn.running_var, bn.num_batches_tracked)]
        with recomputation():
            bn(x)
    for before, after in zip(state, (bn.running_mean, bn.running_var, bn.num_batches_tracked)):
        assert torch.equal(before, after)
    assert int(bn.num_batches_tracked) == 1 and float(bn.running_mean.mean()) > 0.2


def test_clear_errors():
    with pytest.raises(ValueError, match="x must be \\[R, C\\]"):
        batch_norm_act(torch.randn(2, 3, 4), None, None, 1e-5)
    with pytest.raises(ValueError, match="residual"):
        batch_norm_act(torch.randn(4, 3), None, None, 1e-5, torch.randn(4, 2))
    with pytest.raises(ValueError, match="2 rows or more"):
        batch_norm_act(torch.randn(1, 3), None, None, 1e-5)
    with pytest.raises(ValueError, match="running_mean and running_var come together"):
        batch_norm_act(torch.randn(4, 3), None, None, 1e-5, running_mean=torch.zeros(3))
    with pytest.raises(ValueError, match="needs the count"):
        stats = {"running_mean": torch.zeros(3), "running_var": torch.ones(3), "momentum": None}
        batch_norm_act(torch.randn(4, 3), None, None, 1e-5, **stats)
    with pytest.raises(ValueError, match="batch_norm must be one of"):
        with backend.switches(batch_norm="fast"):
            pass
