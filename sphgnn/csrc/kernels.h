// The operators that each instruction set's file (isa_*.cpp) defines in its namespace,
// sphgnn::scalar, sphgnn::avx2 and sphgnn::avx512; ops.cpp registers them.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>
#include <optional>
#include <tuple>

namespace sphgnn {

#define SPHGNN_KERNEL_OPS                                                                        \
  at::Tensor gather_sum(const at::Tensor& src, const at::Tensor& index, int64_t reads);        \
  std::tuple<at::Tensor, at::Tensor> max_children(const at::Tensor& x);                        \
  at::Tensor max_children_backward(const at::Tensor& grad, const at::Tensor& which);           \
  std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> batch_norm_act(                   \
      const at::Tensor& x, const std::optional<at::Tensor>& weight,                            \
      const std::optional<at::Tensor>& bias, const std::optional<at::Tensor>& residual,        \
      double eps, bool relu);                                                                   \
  std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> batch_norm_act_backward(          \
      const at::Tensor& grad, const at::Tensor& x, const std::optional<at::Tensor>& y,         \
      const at::Tensor& mean, const at::Tensor& invstd, const std::optional<at::Tensor>& weight, \
      bool relu, bool residual);                                                                \
  at::Tensor stencil_linear(const at::Tensor& x, const at::Tensor& index,                      \
                            const at::Tensor& weight, const std::optional<at::Tensor>& bias,   \
                            int64_t classes);                                                   \
  at::Tensor stencil_linear_backward_input(const at::Tensor& grad, const at::Tensor& inverse,  \
                                           const at::Tensor& weight, int64_t classes,          \
                                           int64_t sources);                                    \
  at::Tensor stencil_linear_backward_weight(const at::Tensor& grad, const at::Tensor& x,       \
                                            const at::Tensor& index, int64_t classes);

namespace scalar {
SPHGNN_KERNEL_OPS
}
namespace avx2 {
SPHGNN_KERNEL_OPS
}
namespace avx512 {
SPHGNN_KERNEL_OPS
}
#undef SPHGNN_KERNEL_OPS

}  // namespace sphgnn
