// The stencil gather and the product per orientation class of an ordered-neighbour convolution
// in one pass (fp32, with vectors: AVX2 or AVX-512F): no [R, 4 C] stencil tensor is made, forward
// or backward. Compiled once per instruction set (isa_*.cpp) into sphgnn::SPHGNN_SIMD_NS, and
// registered by ops.cpp; without vectors (SPHGNN_SIMD 0) they refuse to run.
//
//   sphgnn::stencil_linear(x [M, C], index [4 R], weight [G N, 4 C], bias? [G N], classes G)
//       -> [R, N]: row r = W^{o(r)} [x[index[4 r]], .., x[index[4 r + 3]]] + b^{o(r)}, where
//       o(r) = r / (R / G): the rows in G equal class blocks, each with its own weights (the rows
//       o N .. o N + N - 1 of weight, as Linear.weight holds them).
//   sphgnn::stencil_linear_backward_input(grad [R, N], inverse [k M], weight, classes, M)
//       -> [M, C]: row m = sum over the k positions p reading it (inverse[j M + m],
//       j = 0 .. k - 1: row p / 4, slot p % 4) of W_{slot}^{o(p / 4)}^T grad[p / 4].
//   sphgnn::stencil_linear_backward_weight(grad [R, N], x, index, classes) -> [G N, 4 C]: class
//       o's block is the sum over its rows of grad[r]^T [x[index[4 r]], .., x[index[4 r + 3]]];
//       partial sums over fixed blocks of rows, added in order (the result does not depend on
//       the number of threads).
//
// The micro-kernels keep a tile of outputs in registers: 16 channels a vector (vec16.h), each
// input value broadcast from the row it is read from (the gather costs no instruction of its
// own). Each output is one sum in a fixed order (over the slots, then the channels; the weight
// gradient's over the rows of fixed blocks), whatever the tile: the instruction sets agree to the
// bit, and the tiles' sizes follow each one's registers.
#pragma once

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <memory>
#include <type_traits>

#include "kernels.h"
#include "simd.h"
#if SPHGNN_SIMD
#include "vec16.h"
#endif

namespace sphgnn {
namespace SPHGNN_SIMD_NS {

constexpr int64_t kSlots = 4;     // a face and its three neighbours
constexpr int64_t kLanes = 16;    // floats per vector
constexpr int64_t kRowTask = 192;  // output rows per task of the forward
constexpr int64_t kMaxReads = 16;  // readers of a source row the input gradient takes
constexpr int64_t kGatherRows = 128;  // stencil rows the weight gradient gathers at a time

#if SPHGNN_SIMD
// The widest register tile: 64 channels on AVX-512 (32 registers), 32 on AVX2 (16 registers,
// each vector two of them).
constexpr int64_t kMaxVectors = kRegisters / kVectorRegisters >= 32 ? 4 : 2;
#else
constexpr int64_t kMaxVectors = 1;
#endif
constexpr bool kWide = kMaxVectors == 4;  // the tiles of AVX-512's 32 registers

constexpr const char* kNoVectors =
    "sphgnn: stencil_linear needs a CPU with AVX2 and FMA or AVX-512F";

void check_operands(const at::Tensor& x, const at::Tensor& weight, int64_t classes) {
  TORCH_CHECK(SPHGNN_SIMD, kNoVectors);
  TORCH_CHECK(x.device().is_cpu() && x.scalar_type() == at::kFloat && x.dim() == 2 &&
                  x.is_contiguous(),
              "sphgnn: x must be a contiguous float32 CPU tensor [M, C], got ", x.sizes());
  TORCH_CHECK(weight.scalar_type() == at::kFloat && weight.dim() == 2 && weight.is_contiguous() &&
                  classes > 0 && weight.size(0) % classes == 0 &&
                  weight.size(1) == kSlots * x.size(1),
              "sphgnn: weight must be a contiguous float32 [G N, 4 C], got ", weight.sizes());
}

int64_t vectors(int64_t channels) { return (channels + kLanes - 1) / kLanes; }

// The channels of the last of a row's vectors.
int64_t tail(int64_t channels) { return channels - kLanes * (vectors(channels) - 1); }

// f(std::integral_constant<int, NV>{}, std::bool_constant<kHalf>{}) for the vectors of a slice
// of `width` channels, NV = 1 .. kMaxVectors of them: run-time counts as template ones. kHalf:
// its last vector's channels end in its low half, which runs alone where it costs half (AVX2:
// 19 channels take 24 lanes, not 32).
template <int NV = 1, typename F>
void with_vectors(int64_t width, const F& f) {
#if SPHGNN_SIMD
  if constexpr (NV < kMaxVectors) {
    if (vectors(width) > NV) return with_vectors<NV + 1>(width, f);
  }
  if constexpr (kHalves) {
    if (tail(width) <= kLanes / 2) return f(std::integral_constant<int, NV>{}, std::true_type{});
  }
#endif
  f(std::integral_constant<int, NV>{}, std::false_type{});
}

// The lanes a slice of `width` channels computes: whole vectors, or halves (kHalves).
int64_t lanes_of(int64_t width) {
#if SPHGNN_SIMD
  if (kHalves) return (width + kLanes / 2 - 1) / (kLanes / 2) * (kLanes / 2);
#endif
  return kLanes * vectors(width);
}

#if SPHGNN_SIMD

// ---------------------------------------------------------------------------------- forward
// acc + a b for the vector v of a tile's NV, the last one's low half only with kHalf.
template <bool kHalf, int NV>
SIMD_INLINE Vec multiply_add(int v, Vec a, Vec b, Vec acc) {
  return kHalf && v == NV - 1 ? fmadd_low(a, b, acc) : fmadd(a, b, acc);
}

// One rank-one step of a register tile: acc[i] += rows[i][k] * w for MR rows, w NV vectors.
template <int MR, int NV, bool kHalf>
SIMD_INLINE void rank_one(Vec (&acc)[MR][NV], const float* w, const float* const (&rows)[MR],
                          int64_t k) {
  Vec wv[NV];
  UNROLL
  for (int v = 0; v < NV; ++v) wv[v] = load(w + kLanes * v);
  UNROLL
  for (int i = 0; i < MR; ++i) {
    const Vec h = set1(rows[i][k]);
    UNROLL
    for (int v = 0; v < NV; ++v) acc[i][v] = multiply_add<kHalf, NV>(v, h, wv[v], acc[i][v]);
  }
}

// MR rows x NV vectors of outputs; wt: the class's weights packed [4 C][ld] (zero beyond N).
template <int MR, int NV, bool kHalf>
SIMD_FN void forward_tile(const float* x, const int64_t* index, int64_t C, const float* wt,
                          int64_t ld, const float* bias, float* out, int64_t N, int rows,
                          int64_t last) {
  Vec acc[MR][NV];
  UNROLL
  for (int v = 0; v < NV; ++v) {
    const Vec b = bias ? loadu(bias + kLanes * v) : zero();
    UNROLL
    for (int i = 0; i < MR; ++i) acc[i][v] = b;
  }
  for (int64_t s = 0; s < kSlots; ++s) {
    const float* src[MR];
    UNROLL
    for (int i = 0; i < MR; ++i) src[i] = x + index[(i < rows ? i : 0) * kSlots + s] * C;
    const float* w = wt + s * C * ld;
    for (int64_t c = 0; c < C; ++c) rank_one<MR, NV, kHalf>(acc, w + c * ld, src, c);
  }
  UNROLL
  for (int i = 0; i < MR; ++i) {  // a compile-time loop: acc stays in registers
    if (i >= rows) break;
    UNROLL
    for (int v = 0; v < NV - 1; ++v) storeu(out + i * N + kLanes * v, acc[i][v]);
    storeu(out + i * N + kLanes * (NV - 1), acc[i][NV - 1], last);
  }
}

template <int NV>
constexpr int forward_rows() {  // rows per tile: MR x NV accumulators, 24 or 12 registers
  if constexpr (kWide) return NV == 1 ? 12 : NV == 2 ? 8 : NV == 3 ? 6 : 4;
  return NV == 1 ? 6 : 3;
}

template <int NV, bool kHalf>
SIMD_FN void forward_rows_of(const float* x, const int64_t* index, int64_t C, const float* wt,
                             int64_t ld, const float* bias, float* out, int64_t N, int64_t width,
                             int64_t begin, int64_t end) {
  constexpr int MR = forward_rows<NV>();
  const int64_t last = tail(width);
  for (int64_t r = begin; r < end; r += MR) {
    const int rows = int(std::min<int64_t>(MR, end - r));
    forward_tile<MR, NV, kHalf>(x, index + r * kSlots, C, wt, ld, bias, out + r * N, N, rows, last);
  }
}

// --------------------------------------------------------------------------- backward input
// MR source rows at a time, NV vectors of input channels; wb packed [G][4][N][ld] (zero beyond
// the slice's channels), W^o_slot^T for each class o and slot. Each row's readers (from
// `inverse`) are taken in the order of their weight set (o, slot): where the MR rows' j-th
// readers share it (most tiles of a closed mesh's layout), each weight vector is loaded once
// for all MR rows instead of once a row.
template <int MR, int NV, bool kHalf>
SIMD_FN void input_tile(const float* grad, const int64_t* inverse, int64_t sources, int64_t reads,
                        int64_t m0, int rows, const float* wb, int64_t ld, int64_t N, int64_t per,
                        int64_t positions, float* out, int64_t C, int64_t last) {
  int64_t reader[MR][kMaxReads];  // the rows reading each source row, by weight set
  int64_t set[MR][kMaxReads];     // their weight sets o * 4 + slot
  for (int i = 0; i < MR; ++i) {
    for (int64_t j = 0; j < reads; ++j) {
      const int64_t p = inverse[j * sources + m0 + (i < rows ? i : 0)];
      TORCH_CHECK(p >= 0 && p < positions, "sphgnn: stencil_linear inverse out of range");
      const int64_t r = p / kSlots;
      int64_t o = 0;  // r / per, without a division (there are a few classes)
      for (int64_t bound = per; r >= bound; bound += per) ++o;
      const int64_t key = o * kSlots + p % kSlots;
      int64_t k = j;  // insertion sort by weight set (ties keep their order)
      for (; k > 0 && set[i][k - 1] > key; --k) {
        set[i][k] = set[i][k - 1];
        reader[i][k] = reader[i][k - 1];
      }
      set[i][k] = key;
      reader[i][k] = r;
    }
  }
  Vec acc[MR][NV];
  UNROLL
  for (int i = 0; i < MR; ++i)
    UNROLL
    for (int v = 0; v < NV; ++v) acc[i][v] = zero();
  for (int64_t j = 0; j < reads; ++j) {
    const float* g[MR];
    bool shared = true;
    UNROLL
    for (int i = 0; i < MR; ++i) {
      g[i] = grad + reader[i][j] * N;
      shared &= set[i][j] == set[0][j];
    }
    if (shared) {
      const float* w = wb + set[0][j] * N * ld;
      for (int64_t n = 0; n < N; ++n) rank_one<MR, NV, kHalf>(acc, w + n * ld, g, n);
      continue;
    }
    const float* w[MR];
    UNROLL
    for (int i = 0; i < MR; ++i) w[i] = wb + set[i][j] * N * ld;
    for (int64_t n = 0; n < N; ++n) {
      UNROLL
      for (int i = 0; i < MR; ++i) {
        const Vec h = set1(g[i][n]);
        UNROLL
        for (int v = 0; v < NV; ++v)
          acc[i][v] = multiply_add<kHalf, NV>(v, h, load(w[i] + n * ld + kLanes * v), acc[i][v]);
      }
    }
  }
  UNROLL
  for (int i = 0; i < MR; ++i) {
    if (i >= rows) break;
    float* o = out + (m0 + i) * C;
    UNROLL
    for (int v = 0; v < NV - 1; ++v) storeu(o + kLanes * v, acc[i][v]);
    storeu(o + kLanes * (NV - 1), acc[i][NV - 1], last);
  }
}

// Source rows a tile of the input gradient: 4 (of at most 4 vectors) on AVX-512; on AVX2 6 of
// one vector, 3 of two.
template <int NV>
constexpr int input_rows() {  // MR x NV accumulators: at most 16 of AVX-512's 32, 12 of AVX2's 16
  if constexpr (kWide) return 4;
  return NV == 1 ? 6 : 3;
}

// -------------------------------------------------------------------------- backward weight
// The gradient of class o's weights is sum_r grad[r]^T h[r] over its rows, h[r] the stencil
// [4 C]. Its register tiles run along one side, 16 values a vector, and broadcast the other:
// along the N outputs (broadcasting h) or along the 4 C inputs (broadcasting grad), whichever
// leaves fewer lanes idle (19 outputs fill 19 of 32 lanes; their 76 inputs 76 of 80).
//
// Broadcast values b0 .. b0 + KT - 1 x NV vectors, summed over `rows` rows (vec [rows][ld],
// aligned and zero beyond the vector side's values, so that every load is a whole one; bcast
// [rows][bcast_ld]) and added to part [B][ld] (the broadcast side's values down, the vector
// side's along).
template <int KT, int NV, bool kHalf>
SIMD_FN void weight_tile(const float* vec, const float* bcast, int64_t bcast_ld, int64_t b0,
                         int64_t rows, float* part, int64_t ld) {
  Vec acc[KT][NV];
  UNROLL
  for (int k = 0; k < KT; ++k)
    UNROLL
    for (int v = 0; v < NV; ++v) acc[k][v] = load(part + (b0 + k) * ld + kLanes * v);
  for (int64_t r = 0; r < rows; ++r) {
    Vec gv[NV];
    UNROLL
    for (int v = 0; v < NV; ++v) gv[v] = load(vec + r * ld + kLanes * v);
    const float* hr = bcast + r * bcast_ld + b0;
    UNROLL
    for (int k = 0; k < KT; ++k) {
      const Vec hv = set1(hr[k]);
      UNROLL
      for (int v = 0; v < NV; ++v) acc[k][v] = multiply_add<kHalf, NV>(v, hv, gv[v], acc[k][v]);
    }
  }
  UNROLL
  for (int k = 0; k < KT; ++k)
    UNROLL
    for (int v = 0; v < NV; ++v) store(part + (b0 + k) * ld + kLanes * v, acc[k][v]);
}

template <int NV>
constexpr int weight_channels() {  // KT x NV accumulators, 24 or 12 registers
  if constexpr (kWide) return NV == 1 ? 24 : NV == 2 ? 12 : NV == 3 ? 8 : 6;
  return NV == 1 ? 6 : 3;
}

// weight_tile with KT = count (1 <= count <= the widest tile): a tile of exactly the values it
// has, no multiply-add spent on a value beyond them.
template <int NV, bool kHalf, int KT = weight_channels<NV>()>
SIMD_INLINE void weight_tile_of(int64_t count, const float* vec, const float* bcast,
                                int64_t bcast_ld, int64_t b0, int64_t rows, float* part,
                                int64_t ld) {
  if constexpr (KT > 1) {
    if (count < KT)
      return weight_tile_of<NV, kHalf, KT - 1>(count, vec, bcast, bcast_ld, b0, rows, part, ld);
  }
  weight_tile<KT, NV, kHalf>(vec, bcast, bcast_ld, b0, rows, part, ld);
}

// The C values of src to dst, a vector at a time (C is a few dozen: a call of memcpy costs more).
SIMD_INLINE void copy_row(const float* src, int64_t C, float* dst) {
  for (int64_t c = 0; c < C; c += kLanes) storeu(dst + c, loadu(src + c, C - c), C - c);
}

// rows rows of C values, src [rows][C] to dst [rows][ld].
SIMD_FN void copy_rows(const float* src, int64_t rows, int64_t C, float* dst, int64_t ld) {
  for (int64_t r = 0; r < rows; ++r) copy_row(src + r * C, C, dst + r * ld);
}

// The stencils of rows r0 .. r0 + rows - 1 into h [rows][ld] (its first 4 C values a row).
SIMD_FN void gather_stencils(const float* x, const int64_t* index, int64_t C, int64_t r0,
                             int64_t rows, float* h, int64_t ld) {
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t s = 0; s < kSlots; ++s)
      copy_row(x + index[(r0 + r) * kSlots + s] * C, C, h + r * ld + s * C);
}

// Every tile of the broadcast side's B values (balanced, at most KT each) over one slice of the
// vector side: its first channel `first`, in NV vectors.
template <int NV, bool kHalf>
SIMD_FN void weight_tiles(const float* vec, const float* bcast, int64_t bcast_ld, int64_t B,
                          int64_t first, int64_t rows, float* part, int64_t ld) {
  constexpr int KT = weight_channels<NV>();
  const int64_t tiles = (B + KT - 1) / KT;
  for (int64_t t = 0; t < tiles; ++t) {
    const int64_t b0 = t * B / tiles, b1 = (t + 1) * B / tiles;
    weight_tile_of<NV, kHalf>(b1 - b0, vec + first, bcast, bcast_ld, b0, rows, part + first, ld);
  }
}

#endif  // SPHGNN_SIMD

// Slices of `total` channels, each at most kMaxVectors vectors, balanced in vectors (so only the
// last slice has a partial vector): the slice `i` of `count` is [first, first + width).
struct Slice {
  int64_t first, width, vectors, ld;
  Slice(int64_t total, int64_t i, int64_t count) {
    const int64_t all = (total + kLanes - 1) / kLanes;
    const int64_t v0 = i * all / count, v1 = (i + 1) * all / count;
    first = kLanes * v0;
    width = std::min(total, kLanes * v1) - first;
    vectors = v1 - v0;
    ld = kLanes * vectors;
  }
};

int64_t slices_of(int64_t total) {
  return std::max<int64_t>(1, (total + kLanes * kMaxVectors - 1) / (kLanes * kMaxVectors));
}

void check_index(const at::Tensor& index, int64_t classes) {
  TORCH_CHECK(index.dim() == 1 && index.scalar_type() == at::kLong && index.is_contiguous() &&
                  index.numel() % (kSlots * classes) == 0,
              "sphgnn: index must be a contiguous int64 [4 R] with R divisible by the classes");
}

constexpr const char* kOutside = "sphgnn: stencil_linear index out of range";

at::Tensor stencil_linear(const at::Tensor& x, const at::Tensor& index, const at::Tensor& weight,
                          const std::optional<at::Tensor>& bias, int64_t classes) {
  check_operands(x, weight, classes);
  check_index(index, classes);
  const int64_t C = x.size(1), K = kSlots * C, R = index.numel() / kSlots;
  const int64_t N = weight.size(0) / classes, per = R / classes;
  TORCH_CHECK(!bias || (bias->numel() == classes * N && bias->scalar_type() == at::kFloat),
              "sphgnn: bias must be float32 [G N]");
  auto out = at::empty({R, N}, x.options());
#if SPHGNN_SIMD
  const auto b = bias ? bias->contiguous() : at::Tensor();
  const float* w = weight.data_ptr<float>();
  const int64_t* idx = index.data_ptr<int64_t>();
  const float* xp = x.data_ptr<float>();
  const int64_t count = slices_of(N), tasks = (per + kRowTask - 1) / kRowTask;
  for (int64_t i = 0; i < count; ++i) {
    const Slice n(N, i, count);
    // [G][K][ld], [G][ld]
    sphgnn::Aligned<float> packed(classes * K * n.ld), shift(classes * n.ld);
    // the transpose in blocks of kLanes inputs: the block's rows of `packed` stay in L1 while
    // each output's kLanes weights are copied in
    for (int64_t o = 0; o < classes; ++o) {
      for (int64_t k0 = 0; k0 < K; k0 += kLanes)
        for (int64_t j = 0; j < n.width; ++j) {
          const float* from = w + (o * N + n.first + j) * K;
          for (int64_t k = k0; k < std::min(k0 + kLanes, K); ++k)
            packed.data[(o * K + k) * n.ld + j] = from[k];
        }
      if (bias)
        for (int64_t j = 0; j < n.width; ++j)
          shift.data[o * n.ld + j] = b.data_ptr<float>()[o * N + n.first + j];
    }
    float* op = out.data_ptr<float>() + n.first;
    std::atomic<bool> outside{false};
    at::parallel_for(0, classes * tasks, 1, [&](int64_t first, int64_t last) {
      for (int64_t t = first; t < last; ++t) {
        const int64_t o = t / tasks, begin = o * per + (t % tasks) * kRowTask;
        const int64_t end = std::min(begin + kRowTask, (o + 1) * per);
        if (!sphgnn::indices_inside(idx + begin * kSlots, (end - begin) * kSlots, x.size(0))) {
          outside = true;
          continue;
        }
        const float* wt = packed.data + o * K * n.ld;
        const float* bo = bias ? shift.data + o * n.ld : nullptr;
        with_vectors(n.width, [&](auto nv, auto half) {
          forward_rows_of<nv, half>(xp, idx, C, wt, n.ld, bo, op, N, n.width, begin, end);
        });
      }
    });
    TORCH_CHECK(!outside, kOutside);
  }
#endif
  return out;
}

at::Tensor stencil_linear_backward_input(const at::Tensor& grad_in, const at::Tensor& inverse,
                                         const at::Tensor& weight, int64_t classes,
                                         int64_t sources) {
  const auto grad = grad_in.contiguous();
  TORCH_CHECK(SPHGNN_SIMD, kNoVectors);
  TORCH_CHECK(grad.scalar_type() == at::kFloat && grad.dim() == 2 &&
                  weight.scalar_type() == at::kFloat && weight.dim() == 2 &&
                  weight.is_contiguous() && weight.size(0) == classes * grad.size(1) &&
                  weight.size(1) % kSlots == 0 && grad.size(0) % classes == 0,
              "sphgnn: grad [R, N] and weight [G N, 4 C] of stencil_linear expected");
  const int64_t R = grad.size(0), N = grad.size(1), K = weight.size(1), C = K / kSlots;
  const int64_t positions = kSlots * R, per = R / classes;
  TORCH_CHECK(inverse.dim() == 1 && inverse.scalar_type() == at::kLong &&
                  inverse.is_contiguous() && inverse.numel() > 0,
              "sphgnn: inverse must be a contiguous int64 [k M]");
  // the inverse of a gather that reads each of the M source rows k times: 4 R = k M positions
  TORCH_CHECK(sources > 0 && inverse.numel() == positions && positions % sources == 0,
              "sphgnn: inverse must hold the 4 R stencil positions, k for each source row");
  const int64_t M = sources, reads = positions / sources;
  TORCH_CHECK(reads <= kMaxReads, "sphgnn: stencil_linear takes at most ", kMaxReads,
              " readers a source row, got ", reads);
  auto out = at::empty({M, C}, grad.options());
#if SPHGNN_SIMD
  const float* w = weight.data_ptr<float>();
  const float* g = grad.data_ptr<float>();
  const int64_t* inv = inverse.data_ptr<int64_t>();
  const int64_t count = slices_of(C);
  for (int64_t i = 0; i < count; ++i) {
    const Slice c(C, i, count);
    // [G][slot][N][ld]: W_slot^o, channels last
    sphgnn::Aligned<float> packed(classes * kSlots * N * c.ld);
    for (int64_t o = 0; o < classes; ++o)
      for (int64_t s = 0; s < kSlots; ++s)
        for (int64_t n = 0; n < N; ++n)
          for (int64_t j = 0; j < c.width; ++j)
            packed.data[((o * kSlots + s) * N + n) * c.ld + j] =
                w[(o * N + n) * K + s * C + c.first + j];
    float* op = out.data_ptr<float>() + c.first;
    with_vectors(c.width, [&](auto nv, auto half) {
      constexpr int MR = input_rows<nv>();
      at::parallel_for(0, (M + MR - 1) / MR, 64, [&](int64_t first, int64_t last) {
        for (int64_t t = first; t < last; ++t) {
          const int64_t m0 = t * MR;
          const int rows = int(std::min<int64_t>(MR, M - m0));
          input_tile<MR, nv, half>(g, inv, M, reads, m0, rows, packed.data, c.ld, N, per,
                                   positions, op, C, tail(c.width));
        }
      });
    });
  }
#endif
  return out;
}

at::Tensor stencil_linear_backward_weight(const at::Tensor& grad_in, const at::Tensor& x,
                                          const at::Tensor& index, int64_t classes) {
  const auto grad = grad_in.contiguous();
  TORCH_CHECK(SPHGNN_SIMD, kNoVectors);
  TORCH_CHECK(x.scalar_type() == at::kFloat && x.dim() == 2 && x.is_contiguous() &&
                  grad.scalar_type() == at::kFloat && grad.dim() == 2 &&
                  index.numel() == kSlots * grad.size(0) && grad.size(0) % classes == 0,
              "sphgnn: grad [R, N], x [M, C] and index [4 R] of stencil_linear expected");
  check_index(index, classes);
  const int64_t R = grad.size(0), N = grad.size(1), C = x.size(1), K = kSlots * C;
  const int64_t per = R / classes;
  const auto blocking = sphgnn::row_blocks(per);  // summed in order: thread-independent
  const int64_t block = blocking.first, blocks = blocking.second;
  auto out = at::empty({classes * N, K}, grad.options());  // every value written below
#if SPHGNN_SIMD
  // vectors along the inputs where they fill more of their lanes: K / lanes(K) > N / lanes(N)
  const bool along_inputs = K * lanes_of(N) > N * lanes_of(K);
  const int64_t V = along_inputs ? K : N, B = along_inputs ? N : K;  // vector, broadcast side
  const int64_t ld = kLanes * vectors(V), count = slices_of(V);
  const float* g = grad.data_ptr<float>();
  const float* xp = x.data_ptr<float>();
  const int64_t* idx = index.data_ptr<int64_t>();
  // [G][block][B][ld], zeroed by its task
  sphgnn::Aligned<float> parts(classes * blocks * B * ld, false);
  std::atomic<bool> outside{false};
  at::parallel_for(0, classes * blocks, 1, [&](int64_t first, int64_t last) {
    // the vector side's rows [kGatherRows][ld], zero beyond its V values (never written), and
    // the stencils' where they are the broadcast side
    sphgnn::Aligned<float> side(kGatherRows * ld), stencils(along_inputs ? 0 : kGatherRows * K);
    float* h = along_inputs ? side.data : stencils.data;
    const int64_t h_ld = along_inputs ? ld : K;
    for (int64_t t = first; t < last; ++t) {
      const int64_t o = t / blocks, begin = o * per + (t % blocks) * block;
      const int64_t end = std::min(begin + block, (o + 1) * per);
      float* part = parts.data + t * B * ld;
      std::fill_n(part, B * ld, 0.f);
      if (!sphgnn::indices_inside(idx + begin * kSlots, (end - begin) * kSlots, x.size(0))) {
        outside = true;
        continue;
      }
      for (int64_t r0 = begin; r0 < end; r0 += kGatherRows) {  // gather, then every tile
        const int64_t rows = std::min(kGatherRows, end - r0);
        gather_stencils(xp, idx, C, r0, rows, h, h_ld);
        const float* gr = g + r0 * N;
        if (!along_inputs) copy_rows(gr, rows, N, side.data, ld);
        const float* bcast = along_inputs ? gr : h;
        const int64_t bcast_ld = along_inputs ? N : K;
        for (int64_t i = 0; i < count; ++i) {
          const Slice v(V, i, count);
          with_vectors(v.width, [&](auto nv, auto half) {
            weight_tiles<nv, half>(side.data, bcast, bcast_ld, B, v.first, rows, part, ld);
          });
        }
      }
    }
  });
  TORCH_CHECK(!outside, kOutside);
  float* op = out.data_ptr<float>();
  at::parallel_for(0, classes * B, 16, [&](int64_t first, int64_t last) {
    for (int64_t ob = first; ob < last; ++ob) {
      const int64_t o = ob / B, b = ob % B;
      for (int64_t j = 0; j < V; ++j) {
        const int64_t n = along_inputs ? b : j, k = along_inputs ? j : b;
        op[(o * N + n) * K + k] =
            sphgnn::in_order_sum(parts.data + (o * blocks * B + b) * ld + j, blocks, B * ld);
      }
    }
  });
#endif
  return out;
}

}  // namespace SPHGNN_SIMD_NS
}  // namespace sphgnn
