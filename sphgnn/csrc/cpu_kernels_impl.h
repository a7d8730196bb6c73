// CPU kernels of sphgnn's node-feature passes (sphgnn/nn/kernels.py builds and loads them; the
// PyTorch compositions of sphgnn/nn/functional.py are their reference and their tests' oracle).
// Compiled once per instruction set (isa_*.cpp), into sphgnn::SPHGNN_SIMD_NS; ops.cpp registers
// them and calls the set the CPU runs (sphgnn::isa()).
//
//   sphgnn::gather_sum(src [M, C], index [k R], k) -> [R, C]
//       row r = src[index[r]] + src[index[R + r]] + ... + src[index[(k - 1) R + r]], added in
//       that order (the backward pass of a gather that reads every source row k times).
//   sphgnn::max_children(x [4P, C]) -> (values [P, C], which uint8 [P, C]): the maximum of each
//       4 consecutive rows and the first row that holds it; max_children_backward(grad, which).
//   sphgnn::batch_norm_act(x [R, C], weight?, bias?, residual?, eps, relu)
//       -> (y, mean, var, invstd): y = max(0, (x - mean) invstd weight + bias + residual) (the max
//       where relu), with each channel's batch mean and biased variance.
//   sphgnn::batch_norm_act_backward(grad, x, y?, mean, invstd, weight?, relu, residual)
//       -> (grad_x, grad_weight, grad_bias, grad_residual) (grad_residual empty without residual).
//
// The statistics are sums over blocks of kBlock rows, each block in the compute type, the blocks
// then added in order in double: the result does not depend on the number of threads. In float32
// and bfloat16 with vectors (SPHGNN_SIMD: AVX2 or AVX-512F, vec16.h's 16 lanes on both, the
// same results to the bit) gather_sum and max_children take the scalar loop's values in its
// order; BatchNorm runs over the rows' values as one flat sequence, each block's sums kept per
// lane and folded to channels (another order of the same sums).
#pragma once

#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <tuple>
#include <type_traits>
#include <vector>

#include "kernels.h"
#include "simd.h"
#if SPHGNN_SIMD
#include "vec16.h"
#endif

namespace sphgnn {
namespace SPHGNN_SIMD_NS {

constexpr int64_t kBlock = 256;  // rows per partial sum
constexpr int64_t kGrain = 4;    // blocks per task of at::parallel_for

void check_rows(const at::Tensor& t, const char* name) {
  TORCH_CHECK(t.device().is_cpu(), "sphgnn: ", name, " must be a CPU tensor");
  TORCH_CHECK(t.dim() == 2 && t.is_contiguous(), "sphgnn: ", name,
              " must be a contiguous [rows, channels] tensor, got ", t.sizes());
}

void check_index(const at::Tensor& index) {
  TORCH_CHECK(index.dim() == 1 && index.scalar_type() == at::kLong && index.is_contiguous(),
              "sphgnn: index must be a contiguous int64 vector");
}

#if SPHGNN_SIMD
// gather_sum's rows [begin, end) for float32 or bfloat16 with vectors: each 16 channels summed
// in float32 registers, in the same order as the scalar loop below and rounded as it rounds (the
// same bits). src rows `stride` values apart.
template <typename scalar_t>
SIMD_FN void gather_sum_rows(const scalar_t* in, int64_t stride, const int64_t* idx,
                             int64_t rows, int64_t reads, int64_t channels, int64_t begin,
                             int64_t end, scalar_t* out) {
  for (int64_t r = begin; r < end; ++r)
    for (int64_t c = 0; c < channels; c += 16) {
      Vec acc = zero();
      for (int64_t j = 0; j < reads; ++j)
        acc = add(acc, loadu(in + idx[j * rows + r] * stride + c, channels - c));
      storeu(out + r * channels + c, acc, channels - c);
    }
}
#endif

// out[r] = src[index[r]] + src[index[R + r]] + ... + src[index[(reads - 1) R + r]], in order.
at::Tensor gather_sum(const at::Tensor& src_in, const at::Tensor& index, int64_t reads) {
  // rows `stride` apart may be read as they are (a slice of a wider tensor's columns)
  const bool rows_apart = src_in.dim() == 2 && src_in.stride(1) == 1 && src_in.size(0) > 0;
  const auto src = rows_apart ? src_in : src_in.contiguous();
  TORCH_CHECK(src.device().is_cpu() && src.dim() == 2, "sphgnn: src must be a CPU [rows, "
              "channels] tensor, got ", src.sizes());
  check_index(index);
  TORCH_CHECK(reads > 0 && index.numel() % reads == 0,
              "sphgnn: the index length must be a multiple of reads");
  const int64_t rows = index.numel() / reads, channels = src.size(1), sources = src.size(0);
  const int64_t stride = rows_apart ? src.stride(0) : channels;
  auto out = at::empty({rows, channels}, src.options());
  const int64_t* idx = index.data_ptr<int64_t>();
  // each task checks the reads of its rows [begin, end) before it reads them
  std::atomic<bool> outside{false};
  const auto rows_inside = [&outside, idx, rows, reads, sources](int64_t begin, int64_t end) {
    for (int64_t j = 0; j < reads; ++j)
      if (!sphgnn::indices_inside(idx + j * rows + begin, end - begin, sources)) {
        outside = true;
        return false;
      }
    return true;
  };
#if SPHGNN_SIMD
  const auto vector_rows = [&](auto* in, auto* o) {
    at::parallel_for(0, rows, 256, [=](int64_t begin, int64_t end) {
      if (rows_inside(begin, end))
        gather_sum_rows(in, stride, idx, rows, reads, channels, begin, end, o);
    });
    TORCH_CHECK(!outside, "sphgnn: gather_sum index out of range");
    return out;
  };
  if (src.scalar_type() == at::kFloat)
    return vector_rows(src.data_ptr<float>(), out.data_ptr<float>());
  if (src.scalar_type() == at::kBFloat16)
    return vector_rows(src.data_ptr<c10::BFloat16>(), out.data_ptr<c10::BFloat16>());
  return scalar::gather_sum(src_in, index, reads);  // float64: the scalar loops
#else
  AT_DISPATCH_FLOATING_TYPES_AND(at::kBFloat16, src.scalar_type(), "gather_sum", [&] {
    using opmath_t = at::opmath_type<scalar_t>;
    const scalar_t* in = src.data_ptr<scalar_t>();
    scalar_t* o = out.data_ptr<scalar_t>();
    at::parallel_for(0, rows, 256, [=](int64_t begin, int64_t end) {
      if (!rows_inside(begin, end)) return;
      std::vector<opmath_t> buffer(channels);
      opmath_t* __restrict__ acc = buffer.data();
      for (int64_t r = begin; r < end; ++r) {
        for (int64_t c = 0; c < channels; ++c) acc[c] = opmath_t(0);
        for (int64_t j = 0; j < reads; ++j) {
          const scalar_t* __restrict__ row = in + idx[j * rows + r] * stride;
          for (int64_t c = 0; c < channels; ++c) acc[c] += opmath_t(row[c]);
        }
        scalar_t* __restrict__ dst = o + r * channels;
        for (int64_t c = 0; c < channels; ++c) dst[c] = scalar_t(acc[c]);
      }
    });
  });
  TORCH_CHECK(!outside, "sphgnn: gather_sum index out of range");
  return out;
#endif
}

#if SPHGNN_SIMD
// max_children's parents [begin, end) for float32 or bfloat16 with vectors, 16 channels at a
// time: the scalar loop's choices (a child replaces the maximum only where it is greater; the
// first NaN wins), its values bit for bit. Lanes beyond the channels load zeros (never NaN).
template <typename scalar_t>
SIMD_FN void max_children_rows(const scalar_t* in, int64_t channels, int64_t begin, int64_t end,
                               scalar_t* out, uint8_t* arg) {
  for (int64_t p = begin; p < end; ++p) {
    const scalar_t* first = in + 4 * p * channels;
    for (int64_t c = 0; c < channels; c += 16) {
      const int64_t n = channels - c;
      Vec best = loadu(first + c, n), nan = best;
      Vec child = zero(), nan_child = child;  // which child, as a float lane
      Cmp seen = is_nan(best);
      for (int j = 1; j < 4; ++j) {
        const Vec v = loadu(first + j * channels + c, n), which = set1(float(j));
        const Cmp above = greater(v, best);
        best = select(above, v, best);
        child = select(above, which, child);
        const Cmp first_nan = but_not(is_nan(v), seen);
        nan = select(first_nan, v, nan);
        nan_child = select(first_nan, which, nan_child);
        seen = either(seen, first_nan);
      }
      store_loaded(out + p * channels + c, select(seen, nan, best), n);
      store_bytes(arg + p * channels + c, select(seen, nan_child, child), n);
    }
  }
}
#endif

// Max pooling over each 4 consecutive rows (a face's children): values [P, C] and which child
// (0..3) gave each, the first of tied ones; a NaN wins, as in torch.max.
std::tuple<at::Tensor, at::Tensor> max_children(const at::Tensor& x) {
  check_rows(x, "x");
  TORCH_CHECK(x.size(0) % 4 == 0, "sphgnn: max_children needs a multiple of 4 rows");
  const int64_t parents = x.size(0) / 4, channels = x.size(1);
  auto values = at::empty({parents, channels}, x.options());
  auto which = at::empty({parents, channels}, x.options().dtype(at::kByte));
#if SPHGNN_SIMD
  const auto vector_rows = [&](auto* in, auto* out) {
    uint8_t* arg = which.data_ptr<uint8_t>();
    at::parallel_for(0, parents, 256, [=](int64_t begin, int64_t end) {
      max_children_rows(in, channels, begin, end, out, arg);
    });
    return std::make_tuple(values, which);
  };
  if (x.scalar_type() == at::kFloat)
    return vector_rows(x.data_ptr<float>(), values.data_ptr<float>());
  if (x.scalar_type() == at::kBFloat16)
    return vector_rows(x.data_ptr<c10::BFloat16>(), values.data_ptr<c10::BFloat16>());
  return scalar::max_children(x);  // float64: the scalar loops
#else
  AT_DISPATCH_FLOATING_TYPES_AND(at::kBFloat16, x.scalar_type(), "max_children", [&] {
    const scalar_t* in = x.data_ptr<scalar_t>();
    scalar_t* out = values.data_ptr<scalar_t>();
    uint8_t* arg = which.data_ptr<uint8_t>();
    at::parallel_for(0, parents, 256, [=](int64_t begin, int64_t end) {
      // per channel: the child of the maximum and a count of NaNs, as float lanes (no branch)
      std::vector<float> buffer(2 * channels);
      float* __restrict__ jc = buffer.data();
      float* __restrict__ nans = jc + channels;
      for (int64_t p = begin; p < end; ++p) {
        const scalar_t* __restrict__ first = in + 4 * p * channels;
        scalar_t* __restrict__ o = out + p * channels;
        for (int64_t c = 0; c < channels; ++c) {
          const float v = float(first[c]);
          o[c] = first[c];
          jc[c] = 0.f;
          nans[c] = float(v != v);
        }
        for (int64_t j = 1; j < 4; ++j) {  // child by child, channels innermost: vectorised
          const scalar_t* __restrict__ row = first + j * channels;
          for (int64_t c = 0; c < channels; ++c) {
            const scalar_t v = row[c], best = o[c];
            const float greater = float(v > best);
            o[c] = v > best ? v : best;
            jc[c] += greater * (float(j) - jc[c]);
            nans[c] += float(v != v);
          }
        }
        uint8_t* __restrict__ a = arg + p * channels;
        for (int64_t c = 0; c < channels; ++c) a[c] = uint8_t(jc[c]);
        for (int64_t c = 0; c < channels; ++c) {
          if (nans[c] == 0.f) continue;
          for (int64_t j = 0; j < 4; ++j) {  // a NaN wins, the first of them, as in torch.max
            const scalar_t v = first[j * channels + c];
            if (v != v) {
              o[c] = v;
              a[c] = uint8_t(j);
              break;
            }
          }
        }
      }
    });
  });
  return {values, which};
#endif
}

// Its backward: each parent's gradient to the child that gave its maximum, 0 to the others (a
// copy, the same code for every instruction set: the scalar one's).
at::Tensor max_children_backward(const at::Tensor& grad_in, const at::Tensor& which) {
#if SPHGNN_SIMD
  return scalar::max_children_backward(grad_in, which);
#else
  const auto grad = grad_in.contiguous();
  check_rows(grad, "grad");
  TORCH_CHECK(which.sizes() == grad.sizes() && which.scalar_type() == at::kByte &&
                  which.is_contiguous(),
              "sphgnn: which must be the forward's uint8 [P, C]");
  const int64_t parents = grad.size(0), channels = grad.size(1);
  auto grad_x = at::empty({4 * parents, channels}, grad.options());
  AT_DISPATCH_FLOATING_TYPES_AND(at::kBFloat16, grad.scalar_type(), "max_children_backward", [&] {
    const scalar_t* g = grad.data_ptr<scalar_t>();
    const uint8_t* arg = which.data_ptr<uint8_t>();
    scalar_t* dx = grad_x.data_ptr<scalar_t>();
    at::parallel_for(0, parents, 256, [=](int64_t begin, int64_t end) {
      // zeros, then each gradient to its child's row: no compare, no branch per value
      std::fill(dx + 4 * begin * channels, dx + 4 * end * channels, scalar_t(0));
      for (int64_t p = begin; p < end; ++p) {
        const scalar_t* __restrict__ gp = g + p * channels;
        const uint8_t* __restrict__ a = arg + p * channels;
        scalar_t* __restrict__ d = dx + 4 * p * channels;
        for (int64_t c = 0; c < channels; ++c) d[int64_t(a[c]) * channels + c] = gp[c];
      }
    });
  });
  return grad_x;
#endif
}

// Per-channel sums of f(row r, channel c) over all rows: block partials in opmath_t, then the
// blocks added in order in double.
template <typename opmath_t, typename F>
std::vector<double> channel_sums(int64_t rows, int64_t channels, const F& f) {
  const int64_t blocks = (rows + kBlock - 1) / kBlock;
  std::vector<opmath_t> partial(blocks * channels, opmath_t(0));
  at::parallel_for(0, blocks, kGrain, [&](int64_t begin, int64_t end) {
    for (int64_t b = begin; b < end; ++b) {
      opmath_t* acc = partial.data() + b * channels;
      const int64_t last = std::min(rows, (b + 1) * kBlock);
      for (int64_t r = b * kBlock; r < last; ++r) f(r, acc);
    }
  });
  std::vector<double> total(channels, 0.0);
  for (int64_t b = 0; b < blocks; ++b)
    for (int64_t c = 0; c < channels; ++c) total[c] += double(partial[b * channels + c]);
  return total;
}

at::ScalarType compute_type(const at::Tensor& x) {
  return x.scalar_type() == at::kDouble ? at::kDouble : at::kFloat;
}

// The forward pass's constants from each channel's sum of (x - mean)^2: the biased variance,
// invstd, and y = x scale + shift (before the residual and the ReLU).
template <typename T>
void normalisation(const std::vector<double>& squares, const at::Tensor& w, const at::Tensor& b,
                   double eps, int64_t rows, int64_t C, const T* mu, T* v, T* is, T* scale,
                   T* shift) {
  for (int64_t c = 0; c < C; ++c) {
    v[c] = T(squares[c] / double(rows));
    is[c] = T(1) / std::sqrt(v[c] + T(eps));
    scale[c] = w.defined() ? w.data_ptr<T>()[c] * is[c] : is[c];
    shift[c] = (b.defined() ? b.data_ptr<T>()[c] : T(0)) - mu[c] * scale[c];
  }
}

// The backward pass's constants from each channel's sums of g' and of g' (x - mean) (g' the
// gradient through the ReLU): grad_bias, grad_weight, and dx = scale g' + a x + shift, with
// a = -scale invstd grad_weight / rows.
template <typename T>
void gradient_constants(const std::vector<double>& sums, const T* mu, const T* is,
                        const at::Tensor& w, int64_t rows, int64_t C, T* gw, T* gb, T* scale,
                        T* a, T* shift) {
  for (int64_t c = 0; c < C; ++c) {
    gb[c] = T(sums[c]);
    gw[c] = T(sums[C + c]) * is[c];
    scale[c] = w.defined() ? w.data_ptr<T>()[c] * is[c] : is[c];
    a[c] = -scale[c] * is[c] * gw[c] / T(rows);
    shift[c] = -scale[c] * T(sums[c] / double(rows)) - a[c] * mu[c];
  }
}

#if SPHGNN_SIMD
// float32 BatchNorm with vectors: the rows' values as one flat sequence, 16 a vector. Flat value i
// is channel i % C, so vector j of a block of whole rows meets the per-channel constants tiled
// to [16 C] (C vectors) at vector j % C. Partial sums are kept the same way, [16 C] per block,
// then folded to channels: 16 values a channel, in order. bfloat16 values are widened to float32
// as they are loaded and rounded as c10::BFloat16 rounds as they are stored.

// [C] -> [16 C]: value i is p[i % C].
std::vector<float> tiled(const float* p, int64_t C) {
  std::vector<float> t(16 * C);
  for (int64_t l = 0; l < 16; ++l) std::copy_n(p, C, t.data() + l * C);
  return t;
}

// acc [16 C] += x, or (x - mean)^2 with `centre` (mean tiled), over `count` values of whole rows.
template <typename scalar_t>
SIMD_FN void flat_sums(const scalar_t* x, int64_t count, int64_t C, const float* centre,
                       float* acc) {
  for (int64_t j = 0, p = 0; 16 * j < count; ++j, p = p + 1 == C ? 0 : p + 1) {
    const int64_t n = count - 16 * j;
    Vec v = loadu(x + 16 * j, n);
    if (centre) {
      v = sub(v, loadu(centre + 16 * p));
      v = mul(v, v);
    }
    storeu(acc + 16 * p, add_first(loadu(acc + 16 * p), v, n));
  }
}

// The gradient through the ReLU at vector j: g where y > 0 (all of g without kRelu), lanes m.
template <bool kRelu, typename scalar_t>
SIMD_INLINE Vec through(const scalar_t* g, const scalar_t* y, int64_t j, int64_t n) {
  const Vec gv = loadu(g + 16 * j, n);
  if constexpr (kRelu) return select(greater(loadu(y + 16 * j, n), zero()), gv, zero());
  return gv;
}

// sum_g [16 C] += g', sum_gx [16 C] += g' (x - mean): the backward pass's sums.
template <bool kRelu, typename scalar_t>
SIMD_FN void flat_grad_sums(const scalar_t* x, const scalar_t* g, const scalar_t* y,
                            int64_t count, int64_t C, const float* centre, float* sum_g,
                            float* sum_gx) {
  for (int64_t j = 0, p = 0; 16 * j < count; ++j, p = p + 1 == C ? 0 : p + 1) {
    const int64_t n = count - 16 * j;
    const Vec gv = through<kRelu>(g, y, j, n);
    const Vec d = sub(loadu(x + 16 * j, n), loadu(centre + 16 * p));
    storeu(sum_g + 16 * p, add(loadu(sum_g + 16 * p), gv));
    storeu(sum_gx + 16 * p, fmadd(gv, d, loadu(sum_gx + 16 * p)));
  }
}

// y = max(0, x scale + shift + residual) (the max with kRelu, the residual with kResidual).
template <bool kRelu, bool kResidual, typename scalar_t>
SIMD_FN void flat_affine(const scalar_t* x, const scalar_t* res, int64_t count, int64_t C,
                         const float* scale, const float* shift, scalar_t* y) {
  for (int64_t j = 0, p = 0; 16 * j < count; ++j, p = p + 1 == C ? 0 : p + 1) {
    const int64_t n = count - 16 * j;
    Vec t = fmadd(loadu(x + 16 * j, n), loadu(scale + 16 * p), loadu(shift + 16 * p));
    if constexpr (kResidual) t = add(t, loadu(res + 16 * j, n));
    if constexpr (kRelu) t = max(t, zero());
    storeu(y + 16 * j, t, n);
  }
}

// dx = scale g' + a x + shift, and dr = g' with kResidual.
template <bool kRelu, bool kResidual, typename scalar_t>
SIMD_FN void flat_affine_grad(const scalar_t* x, const scalar_t* g, const scalar_t* y,
                              int64_t count, int64_t C, const float* scale, const float* a,
                              const float* shift, scalar_t* dx, scalar_t* dr) {
  for (int64_t j = 0, p = 0; 16 * j < count; ++j, p = p + 1 == C ? 0 : p + 1) {
    const int64_t n = count - 16 * j;
    const Vec gv = through<kRelu>(g, y, j, n);
    const Vec t = fmadd(loadu(x + 16 * j, n), loadu(a + 16 * p), loadu(shift + 16 * p));
    storeu(dx + 16 * j, fmadd(gv, loadu(scale + 16 * p), t), n);
    if constexpr (kResidual) storeu(dr + 16 * j, gv, n);
  }
}

// Per-channel sums, `terms` [C] of them, over all rows: f(first value, count, acc) sums one block
// of kBlock rows into acc [terms][16 C], folded to [terms][C] (a channel's 16 values in order);
// the blocks then added in order in double.
template <typename F>
std::vector<double> flat_channel_sums(int64_t rows, int64_t C, int64_t terms, const F& f) {
  const int64_t blocks = (rows + kBlock - 1) / kBlock, width = 16 * C;
  std::vector<float> partial(blocks * terms * C);
  at::parallel_for(0, blocks, kGrain, [&](int64_t begin, int64_t end) {
    std::vector<float> acc(terms * width);
    for (int64_t b = begin; b < end; ++b) {
      std::fill(acc.begin(), acc.end(), 0.f);
      f(b * kBlock * C, (std::min(rows, (b + 1) * kBlock) - b * kBlock) * C, acc.data());
      for (int64_t t = 0; t < terms; ++t)
        for (int64_t c = 0; c < C; ++c) {
          float sum = 0.f;
          for (int64_t l = 0; l < 16; ++l) sum += acc[t * width + l * C + c];
          partial[(b * terms + t) * C + c] = sum;
        }
    }
  });
  std::vector<double> total(terms * C, 0.0);
  for (int64_t b = 0; b < blocks; ++b)
    for (int64_t i = 0; i < terms * C; ++i) total[i] += double(partial[b * terms * C + i]);
  return total;
}

// f(first value, count) for every block of kBlock rows, in parallel.
template <typename F>
void for_blocks(int64_t rows, int64_t C, const F& f) {
  at::parallel_for(0, (rows + kBlock - 1) / kBlock, kGrain, [&](int64_t begin, int64_t end) {
    for (int64_t b = begin; b < end; ++b)
      f(b * kBlock * C, (std::min(rows, (b + 1) * kBlock) - b * kBlock) * C);
  });
}

// batch_norm_act_rows for float32 or bfloat16 with vectors (the statistics in float32).
template <bool kRelu, bool kResidual, typename scalar_t>
void batch_norm_act_vectors(const scalar_t* in, const scalar_t* add, const at::Tensor& w,
                           const at::Tensor& b, double eps, int64_t rows, int64_t C,
                           scalar_t* out, at::Tensor& mean, at::Tensor& var, at::Tensor& invstd) {
  auto sums = flat_channel_sums(rows, C, 1, [&](int64_t first, int64_t count, float* acc) {
    flat_sums(in + first, count, C, nullptr, acc);
  });
  float* m = mean.data_ptr<float>();
  for (int64_t c = 0; c < C; ++c) m[c] = float(sums[c] / double(rows));
  const auto centre = tiled(m, C);
  auto squares = flat_channel_sums(rows, C, 1, [&](int64_t first, int64_t count, float* acc) {
    flat_sums(in + first, count, C, centre.data(), acc);
  });
  std::vector<float> scale(C), shift(C);
  normalisation(squares, w, b, eps, rows, C, m, var.data_ptr<float>(), invstd.data_ptr<float>(),
                scale.data(), shift.data());
  const auto sc = tiled(scale.data(), C), sh = tiled(shift.data(), C);
  for_blocks(rows, C, [&](int64_t first, int64_t count) {
    flat_affine<kRelu, kResidual>(in + first, kResidual ? add + first : nullptr, count, C,
                                  sc.data(), sh.data(), out + first);
  });
}

// batch_norm_act_backward_rows for float32 or bfloat16 with vectors.
template <bool kRelu, bool kResidual, typename scalar_t>
void batch_norm_act_backward_vectors(const scalar_t* in, const scalar_t* g, const scalar_t* out,
                                    const at::Tensor& mean, const at::Tensor& invstd,
                                    const at::Tensor& w, int64_t rows, int64_t C, scalar_t* dx,
                                    scalar_t* dr, at::Tensor& grad_weight,
                                    at::Tensor& grad_bias) {
  const float* mu = mean.data_ptr<float>();
  const float* is = invstd.data_ptr<float>();
  const auto centre = tiled(mu, C);
  auto sums = flat_channel_sums(rows, C, 2, [&](int64_t first, int64_t count, float* acc) {
    flat_grad_sums<kRelu>(in + first, g + first, kRelu ? out + first : nullptr, count, C,
                          centre.data(), acc, acc + 16 * C);
  });
  std::vector<float> scale(C), a(C), shift(C);
  gradient_constants(sums, mu, is, w, rows, C, grad_weight.data_ptr<float>(),
                     grad_bias.data_ptr<float>(), scale.data(), a.data(), shift.data());
  const auto sc = tiled(scale.data(), C), ac = tiled(a.data(), C), sh = tiled(shift.data(), C);
  for_blocks(rows, C, [&](int64_t first, int64_t count) {
    flat_affine_grad<kRelu, kResidual>(in + first, g + first, kRelu ? out + first : nullptr,
                                       count, C, sc.data(), ac.data(), sh.data(), dx + first,
                                       kResidual ? dr + first : nullptr);
  });
}
#endif  // SPHGNN_SIMD

// The forward pass of batch_norm_act over rows of scalar_t (kRelu, kResidual: no branches in
// the inner loops).
template <typename scalar_t, bool kRelu, bool kResidual>
void batch_norm_act_rows(const scalar_t* in, const scalar_t* add, const at::Tensor& w,
                         const at::Tensor& b, double eps, int64_t rows, int64_t channels,
                         scalar_t* out, at::Tensor& mean, at::Tensor& var, at::Tensor& invstd) {
#if SPHGNN_SIMD  // float32 and bfloat16 (batch_norm_act hands float64 to sphgnn::scalar)
  batch_norm_act_vectors<kRelu, kResidual>(in, add, w, b, eps, rows, channels, out, mean, var,
                                           invstd);
#else
  using opmath_t = at::opmath_type<scalar_t>;
  auto sums = channel_sums<opmath_t>(rows, channels, [=](int64_t r, opmath_t* __restrict__ acc) {
    const scalar_t* __restrict__ xr = in + r * channels;
    for (int64_t c = 0; c < channels; ++c) acc[c] += opmath_t(xr[c]);
  });
  opmath_t* m = mean.data_ptr<opmath_t>();
  for (int64_t c = 0; c < channels; ++c) m[c] = opmath_t(sums[c] / double(rows));
  const opmath_t* mu = m;
  auto squares = channel_sums<opmath_t>(rows, channels, [=](int64_t r, opmath_t* __restrict__ acc) {
    const scalar_t* __restrict__ xr = in + r * channels;
    for (int64_t c = 0; c < channels; ++c) {
      const opmath_t d = opmath_t(xr[c]) - mu[c];
      acc[c] += d * d;
    }
  });
  std::vector<opmath_t> scale(channels), shift(channels);
  normalisation(squares, w, b, eps, rows, channels, mu, var.data_ptr<opmath_t>(),
                invstd.data_ptr<opmath_t>(), scale.data(), shift.data());
  const opmath_t* sc = scale.data();
  const opmath_t* sh = shift.data();
  at::parallel_for(0, rows, kBlock, [=](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      const int64_t first = r * channels;
      const scalar_t* __restrict__ xr = in + first;
      const scalar_t* __restrict__ rr = kResidual ? add + first : nullptr;
      scalar_t* __restrict__ yr = out + first;
      for (int64_t c = 0; c < channels; ++c) {
        opmath_t t = opmath_t(xr[c]) * sc[c] + sh[c];
        if constexpr (kResidual) t += opmath_t(rr[c]);
        if constexpr (kRelu) t = t > opmath_t(0) ? t : opmath_t(0);
        yr[c] = scalar_t(t);
      }
    }
  });
#endif
}

// AT_DISPATCH over the dtypes this file's kernels take: float32 and bfloat16 with vectors (the
// vector files hand float64 to sphgnn::scalar), float64 too without.
#if SPHGNN_SIMD
#define SPHGNN_DISPATCH(type, name, ...)                             \
  AT_DISPATCH_SWITCH(type, name, AT_DISPATCH_CASE(at::kFloat, __VA_ARGS__) \
                                     AT_DISPATCH_CASE(at::kBFloat16, __VA_ARGS__))
#else
#define SPHGNN_DISPATCH(type, name, ...) \
  AT_DISPATCH_FLOATING_TYPES_AND(at::kBFloat16, type, name, __VA_ARGS__)
#endif

// Calls f(std::bool_constant<a>{}, std::bool_constant<b>{}): two runtime flags as template ones.
template <typename F>
void with_flags(bool a, bool b, const F& f) {
  using yes = std::true_type;
  using no = std::false_type;
  if (a && b) f(yes{}, yes{});
  else if (a) f(yes{}, no{});
  else if (b) f(no{}, yes{});
  else f(no{}, no{});
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> batch_norm_act(
    const at::Tensor& x, const std::optional<at::Tensor>& weight,
    const std::optional<at::Tensor>& bias, const std::optional<at::Tensor>& residual, double eps,
    bool relu) {
#if SPHGNN_SIMD
  if (x.scalar_type() == at::kDouble)
    return scalar::batch_norm_act(x, weight, bias, residual, eps, relu);
#endif
  check_rows(x, "x");
  const int64_t rows = x.size(0), channels = x.size(1);
  TORCH_CHECK(rows >= 2, "sphgnn: batch statistics need 2 rows or more");
  const auto stats = x.options().dtype(compute_type(x));
  auto mean = at::empty({channels}, stats), var = at::empty({channels}, stats);
  auto invstd = at::empty({channels}, stats);
  auto y = at::empty_like(x);
  at::Tensor w, b, res;
  if (weight) w = weight->to(compute_type(x)).contiguous();
  if (bias) b = bias->to(compute_type(x)).contiguous();
  if (residual) {
    res = residual->contiguous();
    TORCH_CHECK(res.sizes() == x.sizes() && res.scalar_type() == x.scalar_type(),
                "sphgnn: residual must match x");
  }
  SPHGNN_DISPATCH(x.scalar_type(), "batch_norm_act", [&] {
    const scalar_t* add = res.defined() ? res.data_ptr<scalar_t>() : nullptr;
    with_flags(relu, res.defined(), [&](auto relu_tag, auto residual_tag) {
      batch_norm_act_rows<scalar_t, decltype(relu_tag)::value, decltype(residual_tag)::value>(
          x.data_ptr<scalar_t>(), add, w, b, eps, rows, channels, y.data_ptr<scalar_t>(), mean,
          var, invstd);
    });
  });
  return {y, mean, var, invstd};
}

// The backward pass of batch_norm_act over rows of scalar_t; kRelu and kResidual are template
// parameters so that the inner loops carry no branches (a ReLU's mask is half zeros at random).
template <typename scalar_t, bool kRelu, bool kResidual>
void batch_norm_act_backward_rows(const scalar_t* in, const scalar_t* g, const scalar_t* out,
                                  const at::Tensor& mean, const at::Tensor& invstd,
                                  const at::Tensor& w, int64_t rows, int64_t channels,
                                  scalar_t* dx, scalar_t* dr, at::Tensor& grad_weight,
                                  at::Tensor& grad_bias) {
#if SPHGNN_SIMD  // float32 and bfloat16 (batch_norm_act_backward hands float64 to sphgnn::scalar)
  batch_norm_act_backward_vectors<kRelu, kResidual>(in, g, out, mean, invstd, w, rows, channels,
                                                    dx, dr, grad_weight, grad_bias);
#else
  using opmath_t = at::opmath_type<scalar_t>;
  const opmath_t* mu = mean.data_ptr<opmath_t>();
  const opmath_t* is = invstd.data_ptr<opmath_t>();
  // the gradient through the ReLU: g where y > 0, else 0 (both loaded, then selected: no branch)
  auto through = [](const scalar_t* __restrict__ gr, const scalar_t* __restrict__ yr,
                    int64_t c) {
    const opmath_t gc = opmath_t(gr[c]);
    if constexpr (kRelu) {
      const opmath_t yc = opmath_t(yr[c]);
      return yc > opmath_t(0) ? gc : opmath_t(0);
    } else {
      return gc;
    }
  };
  // its sums, and its sums against the centred input
  auto sums = channel_sums<opmath_t>(rows, 2 * channels, [=](int64_t r, opmath_t* acc) {
    const int64_t first = r * channels;
    const scalar_t* __restrict__ xr = in + first;
    const scalar_t* __restrict__ gr = g + first;
    const scalar_t* __restrict__ yr = kRelu ? out + first : nullptr;
    opmath_t* __restrict__ sum_g = acc;
    opmath_t* __restrict__ sum_gx = acc + channels;
    for (int64_t c = 0; c < channels; ++c) {
      const opmath_t gc = through(gr, yr, c);
      sum_g[c] += gc;
      sum_gx[c] += gc * (opmath_t(xr[c]) - mu[c]);
    }
  });
  std::vector<opmath_t> scale(channels), a(channels), shift(channels);
  gradient_constants(sums, mu, is, w, rows, channels, grad_weight.data_ptr<opmath_t>(),
                     grad_bias.data_ptr<opmath_t>(), scale.data(), a.data(), shift.data());
  const opmath_t* sc = scale.data();
  const opmath_t* ac = a.data();
  const opmath_t* sh = shift.data();
  at::parallel_for(0, rows, kBlock, [=](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      const int64_t first = r * channels;
      const scalar_t* __restrict__ xr = in + first;
      const scalar_t* __restrict__ gr = g + first;
      const scalar_t* __restrict__ yr = kRelu ? out + first : nullptr;
      scalar_t* __restrict__ dxr = dx + first;
      scalar_t* __restrict__ drr = kResidual ? dr + first : nullptr;
      for (int64_t c = 0; c < channels; ++c) {
        const opmath_t gc = through(gr, yr, c);
        dxr[c] = scalar_t(sc[c] * gc + ac[c] * opmath_t(xr[c]) + sh[c]);
        if constexpr (kResidual) drr[c] = scalar_t(gc);
      }
    }
  });
#endif
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> batch_norm_act_backward(
    const at::Tensor& grad_in, const at::Tensor& x, const std::optional<at::Tensor>& y,
    const at::Tensor& mean, const at::Tensor& invstd, const std::optional<at::Tensor>& weight,
    bool relu, bool residual) {
#if SPHGNN_SIMD
  if (x.scalar_type() == at::kDouble)
    return scalar::batch_norm_act_backward(grad_in, x, y, mean, invstd, weight, relu, residual);
#endif
  check_rows(x, "x");
  const auto grad = grad_in.to(x.scalar_type()).contiguous();
  TORCH_CHECK(grad.sizes() == x.sizes(), "sphgnn: grad must match x");
  TORCH_CHECK(!relu || (y && y->sizes() == x.sizes() && y->is_contiguous()),
              "sphgnn: the ReLU's backward needs the forward's output y");
  const int64_t rows = x.size(0), channels = x.size(1);
  const auto stats = x.options().dtype(compute_type(x));
  auto grad_weight = at::empty({channels}, stats), grad_bias = at::empty({channels}, stats);
  auto grad_x = at::empty_like(x);
  auto grad_res = residual ? at::empty_like(x) : at::empty({0}, x.options());
  at::Tensor w = weight ? weight->to(compute_type(x)).contiguous() : at::Tensor();
  SPHGNN_DISPATCH(x.scalar_type(), "batch_norm_act_backward", [&] {
    const scalar_t* in = x.data_ptr<scalar_t>();
    const scalar_t* g = grad.data_ptr<scalar_t>();
    const scalar_t* out = relu ? y->data_ptr<scalar_t>() : nullptr;
    scalar_t* dx = grad_x.data_ptr<scalar_t>();
    scalar_t* dr = residual ? grad_res.data_ptr<scalar_t>() : nullptr;
    with_flags(relu, residual, [&](auto relu_tag, auto residual_tag) {
      batch_norm_act_backward_rows<scalar_t, decltype(relu_tag)::value,
                                   decltype(residual_tag)::value>(
          in, g, out, mean, invstd, w, rows, channels, dx, dr, grad_weight, grad_bias);
    });
  });
  return {grad_x, grad_weight, grad_bias, grad_res};
}

}  // namespace SPHGNN_SIMD_NS
}  // namespace sphgnn
