// The autograd nodes of the fused stencil product and of BatchNorm + residual + ReLU, in C++:
// one operator call from Python a layer, forward and backward, where a torch.autograd.Function
// costs tens of microseconds each way (the step of a small model runs about 65 of each).
// They call the operators of ops.cpp and stencil_linear_amx.cpp through the dispatcher, so that
// the profiler and the FLOP counter see the same kernels as before (under inference mode, which
// has no autograd key, a dispatch mode sees the node's operator itself: sphgnn.nn.kernels gives
// the counter its formula).
//
//   sphgnn::stencil_linear_autograd(x, index, inverse?, weight, bias?, classes, amx) -> Tensor:
//       stencil_linear (amx: stencil_linear_amx on x rounded to bf16), its backward by
//       stencil_linear_backward_input (needs the gather's inverse) and _backward_weight.
//   sphgnn::batch_norm_act_autograd(x, weight?, bias?, residual?, running_mean?, running_var?,
//       num_batches_tracked?, momentum?, eps, relu) -> (y, mean, var): batch_norm_act and its
//       backward; the running statistics (when given) updated in place as BatchNorm1d updates
//       them (momentum None: the cumulative average).
//
// Each backward runs once, as Python's once_differentiable: where the backward is itself
// recorded (create_graph), its gradients come out of an error node, so that differentiating
// them again raises.

#include <ATen/ATen.h>
#include <ATen/core/dispatch/Dispatcher.h>
#include <torch/csrc/autograd/custom_function.h>
#include <torch/csrc/autograd/functions/basic_ops.h>
#include <torch/csrc/autograd/functions/utils.h>
#include <torch/library.h>

#include <algorithm>
#include <optional>
#include <tuple>
#include <vector>

namespace sphgnn {
namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;
using OptionalTensor = std::optional<at::Tensor>;

template <typename Signature>
c10::TypedOperatorHandle<Signature> op(const char* name) {
  return c10::Dispatcher::singleton().findSchemaOrThrow(name, "").typed<Signature>();
}

using Product = at::Tensor(const at::Tensor&, const at::Tensor&, const at::Tensor&,
                           const OptionalTensor&, int64_t);
using WeightGradient = at::Tensor(const at::Tensor&, const at::Tensor&, const at::Tensor&,
                                  int64_t);
using InputGradient = at::Tensor(const at::Tensor&, const at::Tensor&, const at::Tensor&,
                                 int64_t, int64_t);
using Quad = std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor>;
using Normalise = Quad(const at::Tensor&, const OptionalTensor&, const OptionalTensor&,
                       const OptionalTensor&, double, bool);
using NormaliseBackward = Quad(const at::Tensor&, const at::Tensor&, const OptionalTensor&,
                               const at::Tensor&, const at::Tensor&, const OptionalTensor&, bool,
                               bool);

bool given(const OptionalTensor& t) { return t.has_value() && t->defined(); }

at::Tensor or_undefined(const OptionalTensor& t) { return given(t) ? *t : at::Tensor(); }

OptionalTensor as_optional(const at::Tensor& t) {
  return t.defined() ? OptionalTensor(t) : std::nullopt;
}

// the gradients a backward computed (under NoGradGuard), as they go back: where the backward is
// itself recorded (create_graph, so grad mode is on here, and an incoming gradient that requires
// grad), their grad_fn is an error node whose edges are the incoming gradients' (so that any
// second derivative through them raises, as once_differentiable's does, however it reaches
// them); else as they are
variable_list once_differentiable(variable_list outputs, const variable_list& grads,
                                  const char* what) {
  const bool recorded =
      at::GradMode::is_enabled() && std::any_of(grads.begin(), grads.end(), [](const auto& g) {
        return g.defined() && g.requires_grad();
      });
  if (!recorded) return outputs;
  const auto error = c10::make_intrusive<torch::autograd::Error>(
      std::string("sphgnn: ") + what +
          "'s backward runs once: a second derivative through the C++ kernels is not supported",
      torch::autograd::collect_next_edges(grads));
  for (auto& out : outputs)
    if (out.defined()) {
      out = out.detach();
      torch::autograd::set_history(out, error);
    }
  return outputs;
}

}  // namespace

// the nodes' names (grad_fn.name()): torch::autograd::CppNode<sphgnn::StencilLinear>, ...
struct StencilLinear : public torch::autograd::Function<StencilLinear> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x, const at::Tensor& index,
                            const OptionalTensor& inverse, const at::Tensor& weight,
                            const OptionalTensor& bias, int64_t classes, bool amx) {
    static const auto fp32 = op<Product>("sphgnn::stencil_linear");
    static const auto bf16 = op<Product>("sphgnn::stencil_linear_amx");
    // with amx the products' operand is x in bf16, kept for the weight gradient
    const at::Tensor operand = amx ? x.to(at::kBFloat16) : x;
    ctx->save_for_backward({operand, index, or_undefined(inverse), weight});
    ctx->saved_data["classes"] = classes;
    ctx->saved_data["amx"] = amx;
    // the gradients' edges count the defined tensors only: inverse may be absent
    const int64_t weight_edge = 2 + given(inverse);
    ctx->saved_data["weight_edge"] = weight_edge;
    ctx->saved_data["bias"] = given(bias);
    ctx->saved_data["dtype"] = x.scalar_type();
    return (amx ? bf16 : fp32).call(operand, index, weight, bias, classes);
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    return once_differentiable(gradients(ctx, grads[0]), grads, "stencil_linear");
  }

  // the forward's inputs' gradients that the backward asks for, one entry an input
  static variable_list gradients(AutogradContext* ctx, const at::Tensor& grad_out) {
    static const auto input = op<InputGradient>("sphgnn::stencil_linear_backward_input");
    static const auto fp32 = op<WeightGradient>("sphgnn::stencil_linear_backward_weight");
    static const auto bf16 = op<WeightGradient>("sphgnn::stencil_linear_amx_backward_weight");
    at::NoGradGuard no_grad;
    const auto saved = ctx->get_saved_variables();
    const at::Tensor &x = saved[0], &index = saved[1], &inverse = saved[2], &weight = saved[3];
    const int64_t classes = ctx->saved_data["classes"].toInt();
    const at::Tensor grad = grad_out.contiguous();
    at::Tensor grad_x, grad_w, grad_b;
    if (ctx->needs_input_grad(0)) {
      TORCH_CHECK(inverse.defined(), "sphgnn: stencil_linear's input gradient needs the inverse");
      grad_x = input.call(grad, inverse, weight, classes, x.size(0))
                   .to(ctx->saved_data["dtype"].toScalarType());
    }
    const int64_t weight_edge = ctx->saved_data["weight_edge"].toInt();
    if (ctx->needs_input_grad(weight_edge))
      grad_w = (ctx->saved_data["amx"].toBool() ? bf16 : fp32).call(grad, x, index, classes);
    if (ctx->saved_data["bias"].toBool() && ctx->needs_input_grad(weight_edge + 1))
      grad_b = grad.view({classes, -1, grad.size(1)}).sum(1).view(-1);
    return {grad_x, at::Tensor(), at::Tensor(), grad_w, grad_b, at::Tensor(), at::Tensor()};
  }
};

namespace {

at::Tensor stencil_linear_autograd(const at::Tensor& x, const at::Tensor& index,
                                   const OptionalTensor& inverse, const at::Tensor& weight,
                                   const OptionalTensor& bias, int64_t classes, bool amx) {
  return StencilLinear::apply(x, index, inverse, weight, bias, classes, amx);
}

// BatchNorm1d's update of its running statistics from a batch's mean and biased variance over
// `rows` rows (the unbiased variance kept), in the same operations as torch's Python does it
void update_running(const at::Tensor& mean, const at::Tensor& var, int64_t rows,
                    const OptionalTensor& running_mean, const OptionalTensor& running_var,
                    const OptionalTensor& tracked, std::optional<double> momentum) {
  if (!given(running_mean)) return;
  TORCH_CHECK(given(running_var), "sphgnn: batch_norm_act takes running_var with running_mean");
  at::NoGradGuard no_grad;
  if (given(tracked)) tracked->add_(1);
  double factor;
  if (momentum.has_value()) {
    factor = *momentum;
  } else {
    TORCH_CHECK(given(tracked),
                "sphgnn: batch_norm_act's cumulative average (momentum None) needs "
                "num_batches_tracked");
    factor = 1.0 / tracked->item<double>();
  }
  running_mean->lerp_(mean.to(running_mean->scalar_type()), factor);
  const at::Tensor unbiased = var * (double(rows) / double(rows - 1));
  running_var->lerp_(unbiased.to(running_var->scalar_type()), factor);
}

}  // namespace

struct BatchNormAct : public torch::autograd::Function<BatchNormAct> {
  static variable_list forward(AutogradContext* ctx, const at::Tensor& x,
                               const OptionalTensor& weight, const OptionalTensor& bias,
                               const OptionalTensor& residual, const OptionalTensor& running_mean,
                               const OptionalTensor& running_var, const OptionalTensor& tracked,
                               std::optional<double> momentum, double eps, bool relu) {
    static const auto normalise = op<Normalise>("sphgnn::batch_norm_act");
    ctx->set_materialize_grads(false);  // no zeros made for the statistics' absent gradients
    auto [y, mean, var, invstd] = normalise.call(x, weight, bias, residual, eps, relu);
    update_running(mean, var, x.size(0), running_mean, running_var, tracked, momentum);
    ctx->save_for_backward(
        {x, relu ? y : at::Tensor(), mean, invstd, or_undefined(weight)});
    // the inputs' dtypes, which their gradients take (-1: no such input)
    const auto dtype = [](const OptionalTensor& t) -> int64_t {
      return given(t) ? int64_t(t->scalar_type()) : -1;
    };
    ctx->saved_data["dtypes"] =
        std::vector<int64_t>{int64_t(x.scalar_type()), dtype(weight), dtype(bias), dtype(residual)};
    ctx->saved_data["relu"] = relu;
    ctx->mark_non_differentiable({mean, var});
    return {y, mean, var};
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    if (!grads[0].defined()) return variable_list(10);  // y unused
    return once_differentiable(gradients(ctx, grads[0]), grads, "batch_norm_act");
  }

  // the gradients of x, weight, bias and residual (where given), then none for the rest
  static variable_list gradients(AutogradContext* ctx, const at::Tensor& grad) {
    static const auto normalise = op<NormaliseBackward>("sphgnn::batch_norm_act_backward");
    at::NoGradGuard no_grad;
    const auto saved = ctx->get_saved_variables();
    const auto dtypes = ctx->saved_data["dtypes"].toIntVector();
    const bool residual = dtypes[3] >= 0;
    auto [dx, dw, db, dr] = normalise.call(grad, saved[0], as_optional(saved[1]), saved[2],
                                           saved[3], as_optional(saved[4]),
                                           ctx->saved_data["relu"].toBool(), residual);
    variable_list out(10);
    const at::Tensor computed[] = {dx, dw, db, dr};
    for (int i = 0; i < 4; ++i)
      if (dtypes[i] >= 0) out[i] = computed[i].to(at::ScalarType(dtypes[i]));
    return out;
  }
};

namespace {

std::tuple<at::Tensor, at::Tensor, at::Tensor> batch_norm_act_autograd(
    const at::Tensor& x, const OptionalTensor& weight, const OptionalTensor& bias,
    const OptionalTensor& residual, const OptionalTensor& running_mean,
    const OptionalTensor& running_var, const OptionalTensor& tracked,
    std::optional<double> momentum, double eps, bool relu) {
  auto out = BatchNormAct::apply(x, weight, bias, residual, running_mean, running_var, tracked,
                                 momentum, eps, relu);
  return {out[0], out[1], out[2]};
}

}  // namespace
}  // namespace sphgnn

TORCH_LIBRARY_FRAGMENT(sphgnn, m) {
  m.def(
      "stencil_linear_autograd(Tensor x, Tensor index, Tensor? inverse, Tensor weight, "
      "Tensor? bias, int classes, bool amx) -> Tensor");
  m.def(
      "batch_norm_act_autograd(Tensor x, Tensor? weight, Tensor? bias, Tensor? residual, "
      "Tensor(a!)? running_mean, Tensor(b!)? running_var, Tensor(c!)? num_batches_tracked, "
      "float? momentum, float eps, bool relu) -> (Tensor, Tensor, Tensor)");
}

// the same function for both keys: with autograd it records the node; under inference mode
// (no autograd key) it only runs the forward
TORCH_LIBRARY_IMPL(sphgnn, Autograd, m) {
  m.impl("stencil_linear_autograd", &sphgnn::stencil_linear_autograd);
  m.impl("batch_norm_act_autograd", &sphgnn::batch_norm_act_autograd);
}

TORCH_LIBRARY_IMPL(sphgnn, CPU, m) {
  m.impl("stencil_linear_autograd", &sphgnn::stencil_linear_autograd);
  m.impl("batch_norm_act_autograd", &sphgnn::batch_norm_act_autograd);
}
