"""Functions the layers are made of: products per orientation class, gathers whose backward
pass is a gather as well, the two fused into the stencil product of a mesh convolution, and
BatchNorm (with its residual and ReLU) over narrow node features.

Each is an autograd function with a hand-written backward pass that keeps every operand in the
layout it is stored in; each is tested against the plain PyTorch expression it replaces.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from .. import backend
from . import kernels
from .tracing import is_exporting


class _ClassLinear(torch.autograd.Function):
    """``G`` equal blocks of rows, each times its own weights: one ``bmm`` forward and two
    backward, every operand in the layout it is stored in (autograd through a transposed view of
    ``Linear.weight`` would copy each weight gradient through a slow transpose). Under autocast
    the products run in its dtype and the gradients come back in the inputs' own dtypes."""

    @staticmethod
    def forward(ctx, h: Tensor, weight: Tensor, bias: Tensor | None, classes: int) -> Tensor:
        device = h.device.type
        dtype = torch.get_autocast_dtype(device) if torch.is_autocast_enabled(device) else None
        ctx.dtypes = h.dtype, weight.dtype, None if bias is None else bias.dtype
        w = weight.view(classes, -1, weight.size(-1)).to(dtype or weight.dtype)  # [G, C_out, K]
        blocks = h.view(classes, -1, h.size(-1)).to(dtype or h.dtype)  # [G, R / G, K]
        ctx.save_for_backward(blocks, w)
        with torch.autocast(device, enabled=False):
            if bias is None:
                out = torch.bmm(blocks, w.transpose(1, 2))
            else:
                b = bias.view(classes, 1, -1).to(dtype or bias.dtype)
                out = torch.baddbmm(b, blocks, w.transpose(1, 2))
        return out.view(-1, w.size(1))

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, ...]:
        blocks, w = ctx.saved_tensors
        h_dtype, w_dtype, b_dtype = ctx.dtypes
        g = grad.reshape(w.size(0), -1, w.size(1)).to(blocks.dtype)  # [G, R / G, C_out]
        grad_h = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            grad_h = torch.bmm(g, w).view(-1, w.size(-1)).to(h_dtype)
        if ctx.needs_input_grad[1]:
            grad_w = torch.bmm(g.transpose(1, 2), blocks).view(-1, w.size(-1)).to(w_dtype)
        if b_dtype is not None and ctx.needs_input_grad[2]:
            grad_b = g.sum(1).view(-1).to(b_dtype)
        return grad_h, grad_w, grad_b, None


def class_linear(h: Tensor, weight: Tensor, bias: Tensor | None, classes: int) -> Tensor:
    r"""Rows in ``classes`` equal blocks, block :math:`o` times its own weights:
    :math:`\mathbf{y}_i = \mathbf{W}^{o(i)} \mathbf{h}_i + \mathbf{b}^{o(i)}`.

    Args:
        h: ``[R, K]``, the rows of block ``o`` at ``o R / G .. (o + 1) R / G - 1``.
        weight: ``[G C_out, K]`` (``Linear.weight``: the rows of block ``o``'s weights are
            ``o C_out .. (o + 1) C_out - 1``).
        bias: ``[G C_out]`` or ``None``.
        classes: the number of blocks ``G``.

    Returns:
        ``[R, C_out]``.
    """
    if h.dim() != 2 or h.size(0) % classes or weight.size(0) % classes:
        raise ValueError(
            f"class_linear: h must be [R, K] with R and the weight rows divisible by "
            f"{classes}, got h {list(h.shape)} and weight {list(weight.shape)}"
        )
    return _ClassLinear.apply(h, weight, bias, classes)


class _GatherRows(torch.autograd.Function):
    """``x.index_select(0, index)`` whose backward reads, for each row of ``x``, the ``k``
    positions of ``index`` that read it (``inverse``, :func:`gather_inverse`) and sums them: one
    gather and one sum of ``k`` contiguous blocks instead of ``index_add_``'s scattered ones."""

    @staticmethod
    def forward(ctx, x: Tensor, index: Tensor, inverse: Tensor) -> Tensor:
        ctx.save_for_backward(inverse)
        ctx.rows = x.size(0)
        return x.index_select(0, index)

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, ...]:
        (inverse,) = ctx.saved_tensors
        reads = inverse.numel() // ctx.rows
        if reads == 1:
            return grad.index_select(0, inverse), None, None
        # the k reads of a row are k blocks apart: one sum over the blocks, which adds them in
        # turn, in the order of the positions, as index_add_ adds them (the same to the last bit)
        return kernels.gather_sum(grad, inverse, reads), None, None


def gather_inverse(index: Tensor, rows: int) -> Tensor | None:
    """When every row ``0 .. rows - 1`` is read ``k`` times by ``index``, the positions that read
    them, ``[k * rows]``: entry ``j * rows + m`` is the ``j``-th position reading row ``m``; else
    ``None``. Reads a count (a host sync on a GPU): build it once per topology and batch size."""
    if rows == 0 or index.numel() % rows:
        return None
    reads = index.numel() // rows
    counts = torch.bincount(index, minlength=rows)
    if counts.numel() != rows or not bool((counts == reads).all()):
        return None
    return torch.argsort(index, stable=True).view(rows, reads).t().reshape(-1)


def gather_rows(x: Tensor, index: Tensor, inverse: Tensor | None = None) -> Tensor:
    r"""``x.index_select(0, index)``: rows ``[len(index), ...]`` of ``x`` ``[M, ...]``.

    With ``inverse`` (:func:`gather_inverse` of ``index``: every row of ``x`` read ``k`` times)
    and ``sphgnn.backend.gather_backward`` choosing it (:mod:`sphgnn.backend`), the gradient
    :math:`\partial x_m = \sum_{p:\, index_p = m} \partial y_p` is one gather of the ``k``
    positions per row and a sum, not scattered adds. Traced exports use the plain gather.
    """
    mode = backend.gather_backward
    if mode == "auto":
        widest = backend.gather_backward_max_channels
        if kernels.available(x) is not None:
            widest = backend.kernel_gather_backward_max_channels
        narrow = x.dim() == 2 and x.size(1) <= widest
        mode = "gather" if narrow else "scatter"
    if (
        inverse is None
        or mode != "gather"
        or not (torch.is_grad_enabled() and x.requires_grad)
        or torch.onnx.is_in_onnx_export()
    ):
        return x.index_select(0, index)
    return _GatherRows.apply(x, index, inverse)


def fuses_stencil_linear(
    x: Tensor, weight: Tensor, bias: Tensor | None, inverse: Tensor | None, classes: int
) -> bool:
    """Whether :func:`stencil_linear` runs the C++ kernels for these operands (``classes`` weight
    sets): ``sphgnn.backend.stencil_linear`` (``"auto"``: up to
    ``kernel_stencil_linear_max_channels`` channels in and out), float32 CPU tensors on a CPU the
    kernel runs on, not exported (:func:`~sphgnn.nn.tracing.is_exporting`: under
    ``torch.compile`` the kernels run), and the gather's inverse where ``x`` needs a gradient.
    Under CPU autocast only up to ``kernel_stencil_linear_autocast_max_channels``: with bf16 on a
    CPU with AMX the kernels with bf16 products on AMX tiles (``x`` of any float dtype; fp32
    out), elsewhere in training only the fp32 kernel on ``x`` cast to fp32."""
    return _stencil_kernels(x, weight, bias, inverse, classes) is not None


def _stencil_kernels(
    x: Tensor, weight: Tensor, bias: Tensor | None, inverse: Tensor | None, classes: int
) -> tuple[object, bool] | None:
    """The kernels' namespace and whether they are the AMX ones where
    :func:`fuses_stencil_linear` holds, else ``None``."""
    mode = backend.stencil_linear
    backend.check("stencil_linear", mode)
    if mode == "composed" or is_exporting():
        return None
    if x.dim() != 2 or weight.dim() != 2 or x.size(0) == 0 or x.device.type != "cpu":
        return None
    widest = max(x.size(1), weight.size(0) // classes)
    if inverse is None and torch.is_grad_enabled() and x.requires_grad:
        return None
    if inverse is not None and inverse.numel() > 16 * x.size(0):  # the kernel's readers a row
        return None
    if mode == "auto" and widest > backend.kernel_stencil_linear_max_channels:
        return None
    tensors = (weight,) if bias is None else (weight, bias)
    if not torch.is_autocast_enabled("cpu"):
        ops = kernels.stencil_linear_ops(*tensors) if x.dtype == torch.float32 else None
        return None if ops is None else (ops, False)
    backend.check("kernel_stencil_linear_amx", backend.kernel_stencil_linear_amx)
    if widest > backend.kernel_stencil_linear_autocast_max_channels:
        return None  # wider, the library's bf16 product is the faster one
    if torch.get_autocast_dtype("cpu") == torch.bfloat16 and backend.kernel_stencil_linear_amx:
        ops = kernels.stencil_linear_amx_ops(*tensors)  # on AMX: training or not
        if ops is not None:
            return ops, True
    if not torch.is_grad_enabled():  # else in training only: without autograd the bf16 product
        return None  # is the faster one; in training the fp32 kernel, x cast to fp32
    ops = kernels.stencil_linear_ops(*tensors)
    return None if ops is None else (ops, False)


def fused_stencil_linear(
    x: Tensor,
    index: Tensor,
    inverse: Tensor | None,
    weight: Tensor,
    bias: Tensor | None,
    classes: int,
) -> Tensor | None:
    """:func:`stencil_linear` by the C++ kernels where :func:`fuses_stencil_linear` holds, else
    ``None``: for a caller with a fallback of its own (the decision is made once)."""
    if index.numel() % (4 * classes) or weight.size(0) % classes or weight.size(1) != 4 * x.size(1):
        raise ValueError(
            f"stencil_linear: index must hold 4 rows a stencil for {classes} equal class blocks "
            f"and weight must be [G C_out, 4 C], got index {list(index.shape)}, x "
            f"{list(x.shape)} and weight {list(weight.shape)}"
        )
    fused = _stencil_kernels(x, weight, bias, inverse, classes)
    if fused is None:
        return None
    ops, amx = fused  # under autocast: bf16 products on AMX, else x cast to fp32
    x = x.contiguous() if amx else x.float().contiguous()
    # one C++ autograd node (sphgnn/csrc/autograd.cpp): the forward keeps x, not its [R, 4 C]
    # stencils; the backward reads each row's readers from the gather's inverse (x's gradient)
    # and the stencils from x again (the weights'). With amx (bf16 autocast) the forward and the
    # weight gradient multiply on AMX tiles, x and the gradient rounded to bf16 for the products
    # only: the output and x's gradient stay fp32
    return ops.stencil_linear_autograd(
        x, index.contiguous(), inverse, weight.contiguous(), bias, classes, amx
    )


def stencil_linear(
    x: Tensor,
    index: Tensor,
    inverse: Tensor | None,
    weight: Tensor,
    bias: Tensor | None,
    classes: int,
) -> Tensor:
    r"""The stencil gather and the product per orientation class of a mesh convolution:

    .. math::
        \mathbf{y}_r = \mathbf{W}^{o(r)} \big[\mathbf{x}_{i_{4r}} \,\|\, \mathbf{x}_{i_{4r+1}}
            \,\|\, \mathbf{x}_{i_{4r+2}} \,\|\, \mathbf{x}_{i_{4r+3}}\big] + \mathbf{b}^{o(r)},

    the rows in ``classes`` equal blocks, block :math:`o` with its own weights. Where
    :func:`fuses_stencil_linear` holds, the C++ kernel (no ``[R, 4 C]`` stencil tensor is made,
    forward or backward); else the reference, :func:`gather_rows` then :func:`class_linear`
    (``F.linear`` with one class).

    Args:
        x: ``[M, C]`` rows (a :class:`~sphgnn.nn.GroupedLayout`'s).
        index: ``[4 R]`` the stencil rows (a :class:`~sphgnn.nn.LayoutStencil`'s ``index``).
        inverse: the gather's inverse (:func:`gather_inverse`, the stencil's ``inverse``) or
            ``None``.
        weight: ``[G C_out, 4 C]`` (``Linear.weight``, block ``o`` at rows ``o C_out ..``).
        bias: ``[G C_out]`` or ``None``.
        classes: the number of blocks ``G``.

    Returns:
        ``[R, C_out]``.
    """
    out = fused_stencil_linear(x, index, inverse, weight, bias, classes)
    if out is not None:
        return out
    h = gather_rows(x, index, inverse).view(index.numel() // 4, -1)
    if classes == 1:
        return F.linear(h, weight, bias)
    return class_linear(h, weight, bias, classes)


class _MaxOfChildren(torch.autograd.Function):
    """The maximum of each 4 consecutive rows by the C++ kernel, which keeps the child that gave
    each maximum (one byte) for the backward pass."""

    @staticmethod
    def forward(ctx, x: Tensor, ops: object) -> Tensor:
        values, which = ops.max_children(x)
        ctx.save_for_backward(which)
        ctx.ops = ops
        return values

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, ...]:
        (which,) = ctx.saved_tensors
        return ctx.ops.max_children_backward(grad, which), None


def max_of_children(x: Tensor, children: int = 4) -> Tensor:
    """The maximum over each ``children`` consecutive rows of the node dim: ``[..., N, C]`` ->
    ``[..., N / children, C]``, as ``x.unflatten(-2, (-1, children)).max(-2).values`` (the first
    of tied rows takes the whole gradient; a NaN propagates). Four children on the CPU: the C++
    kernel (:mod:`sphgnn.nn.kernels`), else that expression."""
    ops = None if is_exporting() or children != 4 or x.dim() < 2 else kernels.available(x)
    if ops is None:
        return x.unflatten(-2, (x.size(-2) // children, children)).max(dim=-2).values
    flat = x.contiguous().view(-1, x.size(-1))
    out = _MaxOfChildren.apply(flat, ops)
    return out.view(*x.shape[:-2], x.size(-2) // children, x.size(-1))


def _fold(rows: int, channels: int) -> int:
    """How many consecutive rows of ``[rows, channels]`` features one row of the elementwise
    passes holds: a power of two dividing ``rows``, up to 256 values a row. PyTorch's elementwise
    kernels and column sums run along the last dim; over rows of 19 or 38 floats their loops
    barely vectorise, over the folded rows (the per-channel vectors tiled to match) they do."""
    fold = 1
    while fold * channels < 256 and rows % (2 * fold) == 0:
        fold *= 2
    return fold


def _column_sums(x: Tensor, fold: int) -> Tensor:
    """Per-channel sums of folded rows ``[rows / fold, fold C]`` -> ``[C]``."""
    return x.sum(0).view(fold, -1).sum(0)


class _BatchNormAct(torch.autograd.Function):
    """BatchNorm with batch statistics, then ``+ residual``, then ReLU by PyTorch operations over
    folded rows (:func:`_fold`): 5 to 7 passes forward, 6 backward; in fp32 at least. The
    reference of the C++ kernels' node (``sphgnn/csrc/autograd.cpp``: three passes over the
    features forward and two backward)."""

    @staticmethod
    def forward(ctx, x, weight, bias, residual, eps: float, relu: bool):
        ctx.dtypes = [x.dtype] + [None if t is None else t.dtype for t in (weight, bias, residual)]
        ctx.relu = relu
        ctx.set_materialize_grads(False)  # no zeros made for the statistics' absent gradients
        rows, channels = x.shape
        fold = _fold(rows, channels)
        dtype = x.dtype
        compute = torch.promote_types(dtype, torch.float32)
        xf = x.to(compute).view(rows // fold, fold * channels)
        mean = _column_sums(xf, fold) / rows
        centred = xf - mean.repeat(fold)
        var = _column_sums(centred.square_(), fold) / rows  # biased: the normalisation's
        invstd = torch.rsqrt(var + eps)
        scale = invstd if weight is None else weight.to(compute) * invstd
        shift = -mean * scale if bias is None else bias.to(compute) - mean * scale
        tiled = torch.stack([shift, scale]).repeat(1, fold)
        y = torch.addcmul(tiled[0], xf, tiled[1])
        if residual is not None:
            y.add_(residual.reshape(y.shape))
        if relu:
            y.clamp_min_(0)
        ctx.save_for_backward(xf, y if relu else None, mean, invstd, scale)
        ctx.fold = fold
        ctx.mark_non_differentiable(mean, var)
        return y.view(rows, channels).to(dtype), mean, var

    @staticmethod
    def backward(ctx, grad, _mean, _var):
        if grad is None:  # y unused
            return (None,) * 6
        xf, y, mean, invstd, scale = ctx.saved_tensors
        fold = ctx.fold
        g = grad.to(xf.dtype).reshape(xf.shape)
        if ctx.relu:
            g = torch.ops.aten.threshold_backward(g, y, 0)
        rows = xf.size(0) * fold
        grad_bias = _column_sums(g, fold)
        grad_weight = (_column_sums(g * xf, fold) - mean * grad_bias) * invstd
        # dx = scale (g - mean(g) - xhat mean(g xhat)) = scale g + a x + c, per channel
        a = -scale * invstd * grad_weight / rows
        tiled = torch.stack([-scale * grad_bias / rows - a * mean, a, scale]).repeat(1, fold)
        grad_x = torch.addcmul(tiled[0], xf, tiled[1]).addcmul_(g, tiled[2])
        grad_x = grad_x.view(-1, mean.numel())
        grads = [grad_x, grad_weight, grad_bias, g.view_as(grad_x)]
        grads = [None if d is None else t.to(d) for t, d in zip(grads, ctx.dtypes)]
        return *grads, None, None


def batch_norm_act(
    x: Tensor,
    weight: Tensor | None,
    bias: Tensor | None,
    eps: float,
    residual: Tensor | None = None,
    relu: bool = False,
    running_mean: Tensor | None = None,
    running_var: Tensor | None = None,
    num_batches_tracked: Tensor | None = None,
    momentum: float | None = 0.1,
) -> tuple[Tensor, Tensor, Tensor]:
    r"""BatchNorm with the batch's statistics, a residual and a ReLU in one autograd node:

    .. math::
        \mathbf{y} = \mathrm{ReLU}\Big(\gamma \odot \frac{\mathbf{x} - \mu}
        {\sqrt{\sigma^2 + \epsilon}} + \beta + \mathbf{r}\Big)

    with :math:`\mu, \sigma^2` each channel's mean and biased variance over the rows. On the CPU
    the C++ kernels (:mod:`sphgnn.nn.kernels`) in one C++ autograd node; else PyTorch operations
    in fp32 (or ``x``'s wider dtype) over rows folded to a few hundred values (:func:`_fold`): at
    19 to 38 channels 1.5 to 3 times faster than ``F.batch_norm`` and ``relu`` on the CPU
    (docs/benchmarks.md).

    Args:
        x: ``[R, C]``.
        weight, bias: ``[C]`` (``None``: 1 and 0).
        eps: added to the variance.
        residual: ``[R, C]`` added before the ReLU, or ``None``.
        relu: rectify the sum.
        running_mean, running_var: ``[C]`` buffers updated in place as ``BatchNorm1d`` updates
            them (the unbiased variance), or ``None`` (both) to leave them.
        num_batches_tracked: the count of updates, incremented with them, or ``None``.
        momentum: the update's factor; ``None``: the cumulative average (``1 /`` the count).

    Returns:
        ``y`` ``[R, C]`` (``x``'s dtype), and the batch mean and biased variance ``[C]`` (at
        least fp32, not differentiable).
    """
    if x.dim() != 2 or (residual is not None and residual.shape != x.shape):
        raise ValueError(
            f"batch_norm_act: x must be [R, C] and residual the same shape, got x "
            f"{list(x.shape)}" + ("" if residual is None else f", residual {list(residual.shape)}")
        )
    if x.size(0) < 2:
        raise ValueError(f"batch_norm_act: batch statistics need 2 rows or more, got {x.size(0)}")
    if (running_mean is None) != (running_var is None):
        raise ValueError("batch_norm_act: running_mean and running_var come together")
    if momentum is None and running_mean is not None and num_batches_tracked is None:
        raise ValueError("batch_norm_act: momentum None (a cumulative average) needs the count")
    x = x.contiguous()
    ops = kernels.available(x) if residual is None or residual.dtype == x.dtype else None
    if ops is not None:  # one C++ pass for the statistics' sums and one for y, and the update
        stats = (running_mean, running_var, num_batches_tracked, momentum)
        return ops.batch_norm_act_autograd(x, weight, bias, residual, *stats, eps, relu)
    y, mean, var = _BatchNormAct.apply(x, weight, bias, residual, eps, relu)
    if running_mean is not None:
        with torch.no_grad():  # as sphgnn/csrc/autograd.cpp's update_running
            if num_batches_tracked is not None:
                num_batches_tracked.add_(1)
            factor = 1.0 / float(num_batches_tracked) if momentum is None else momentum
            rows = x.size(0)
            running_mean.lerp_(mean.to(running_mean.dtype), factor)
            unbiased = var * (rows / (rows - 1))
            running_var.lerp_(unbiased.to(running_var.dtype), factor)
    return y, mean, var


__all__ = [
    "batch_norm_act",
    "class_linear",
    "fused_stencil_linear",
    "fuses_stencil_linear",
    "gather_inverse",
    "gather_rows",
    "max_of_children",
    "stencil_linear",
]
