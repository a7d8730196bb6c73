// The operators of torch.ops.sphgnn (the AMX ones register in stencil_linear_amx.cpp). Each runs
// the kernels of the widest instruction set this CPU has, within sphgnn::limit_isa: AVX-512F,
// AVX2 with FMA, or none (isa_*.cpp compile cpu_kernels_impl.h and stencil_linear_impl.h for
// each; without vectors the fused stencil product refuses to run).
//
//   sphgnn::kernel_isa() -> str: "avx512", "avx2" or "scalar", the set the kernels run now.
//   sphgnn::limit_isa(str widest) -> str: take at most `widest` ("avx512" lifts the limit);
//       returns the set the kernels then run (sphgnn.backend.kernel_isa sets it).

#include <ATen/core/Tensor.h>
#include <torch/library.h>

#include <optional>
#include <string>
#include <tuple>

#include "kernels.h"
#include "simd.h"

namespace sphgnn {

namespace {

// ByIsa<scalar::f, avx2::f, avx512::f>::call: f of the instruction set the kernels run.
template <auto... kFunctions>
struct ByIsa;

template <typename R, typename... A, R (*kScalar)(A...), R (*kAvx2)(A...), R (*kAvx512)(A...)>
struct ByIsa<kScalar, kAvx2, kAvx512> {
  static R call(A... args) {
    switch (isa()) {
      case Isa::kAvx512: return kAvx512(args...);
      case Isa::kAvx2: return kAvx2(args...);
      default: return kScalar(args...);
    }
  }
};

#define SPHGNN_BY_ISA(op) \
  &sphgnn::ByIsa<&sphgnn::scalar::op, &sphgnn::avx2::op, &sphgnn::avx512::op>::call

constexpr const char* kNames[] = {"scalar", "avx2", "avx512"};

std::string kernel_isa() { return kNames[int(isa())]; }

std::string limit_isa(const std::string& widest) {
  for (int level = 0; level < 3; ++level)
    if (widest == kNames[level]) {
      isa_limit().store(level);
      return kernel_isa();
    }
  TORCH_CHECK(false, "sphgnn: limit_isa takes \"scalar\", \"avx2\" or \"avx512\", got \"", widest,
              "\"");
}

}  // namespace
}  // namespace sphgnn

TORCH_LIBRARY(sphgnn, m) {
  m.def("kernel_isa() -> str", &sphgnn::kernel_isa);
  m.def("limit_isa(str widest) -> str", &sphgnn::limit_isa);
  m.def("gather_sum(Tensor src, Tensor index, int reads) -> Tensor");
  m.def("max_children(Tensor x) -> (Tensor, Tensor)");
  m.def("max_children_backward(Tensor grad, Tensor which) -> Tensor");
  m.def(
      "batch_norm_act(Tensor x, Tensor? weight, Tensor? bias, Tensor? residual, float eps, "
      "bool relu) -> (Tensor, Tensor, Tensor, Tensor)");
  m.def(
      "batch_norm_act_backward(Tensor grad, Tensor x, Tensor? y, Tensor mean, Tensor invstd, "
      "Tensor? weight, bool relu, bool residual) -> (Tensor, Tensor, Tensor, Tensor)");
  m.def(
      "stencil_linear(Tensor x, Tensor index, Tensor weight, Tensor? bias, int classes) -> "
      "Tensor");
  m.def(
      "stencil_linear_backward_input(Tensor grad, Tensor inverse, Tensor weight, int classes, "
      "int sources) -> Tensor");
  m.def(
      "stencil_linear_backward_weight(Tensor grad, Tensor x, Tensor index, int classes) -> Tensor");
}

TORCH_LIBRARY_IMPL(sphgnn, CPU, m) {
  m.impl("gather_sum", SPHGNN_BY_ISA(gather_sum));
  m.impl("max_children", SPHGNN_BY_ISA(max_children));
  m.impl("max_children_backward", SPHGNN_BY_ISA(max_children_backward));
  m.impl("batch_norm_act", SPHGNN_BY_ISA(batch_norm_act));
  m.impl("batch_norm_act_backward", SPHGNN_BY_ISA(batch_norm_act_backward));
  m.impl("stencil_linear", SPHGNN_BY_ISA(stencil_linear));
  m.impl("stencil_linear_backward_input", SPHGNN_BY_ISA(stencil_linear_backward_input));
  m.impl("stencil_linear_backward_weight", SPHGNN_BY_ISA(stencil_linear_backward_weight));
}
