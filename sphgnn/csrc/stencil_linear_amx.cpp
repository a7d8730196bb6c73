// The fused stencil product of stencil_linear_impl.h with its products in bfloat16 on AMX tiles
// (Intel Sapphire Rapids and later), for layers under bf16 autocast: the products' operands
// rounded to bf16, their sums and the features in float32, no [R, 4 C] stencil tensor kept for
// the backward pass.
//
//   sphgnn::stencil_linear_amx(x bf16 [M, C], index [4 R], weight f32 [G N, 4 C], bias? f32,
//       classes G) -> f32 [R, N]: stencil_linear's product on x and weight rounded to bf16,
//       summed in float32, plus the bias.
//   sphgnn::stencil_linear_amx_backward_weight(grad f32 [R, N], x bf16, index, classes)
//       -> f32 [G N, 4 C]: class o's block sum_r grad[r]^T stencil[r], grad rounded to bf16,
//       summed in float32 over fixed blocks of rows added in order (independent of the thread
//       count).
//   sphgnn::stencil_linear_amx_supported() -> bool: AMX-BF16 on the CPU and the tile state
//       granted by the kernel (Linux's arch_prctl), and AVX-512 for the gathers.
//
// (The input gradient takes stencil_linear_impl.h's float32 kernel: at these widths it is the
// faster one. Rounding the features and x's gradient to bf16 between layers as well cost the
// synthetic default's accuracy in training, 3 of 3 seeds.)
//
// A tile product C[16 x 16] += A[16 x 32] B[32 x 16] takes A's 16 rows of 32 bf16 values and B
// as 16 rows of 16 pairs (the pairs along the sum). The forward's A is 16 stencil rows gathered
// in a buffer, B the class's weights packed by pairs; the weight gradient's A is the gradient
// transposed (outputs down, rows along), B the stencils packed by pairs of rows.

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <vector>

#include "simd.h"

#if SPHGNN_AVX512
#include <cpuid.h>
#include <immintrin.h>
#include <sys/syscall.h>
#include <unistd.h>
#define AMX_FN __attribute__((target("amx-tile,amx-bf16,avx512f,avx512bw,avx512vl")))
#define AMX_INLINE \
  __attribute__((target("amx-tile,amx-bf16,avx512f,avx512bw,avx512vl"), always_inline)) inline
#endif

namespace {

using BF16 = c10::BFloat16;

constexpr int64_t kSlots = 4;      // a face and its three neighbours
constexpr int64_t kLanes = 16;     // floats per vector, columns of a C tile
constexpr int64_t kRows = 16;      // rows of a tile
constexpr int64_t kDepth = 32;     // bf16 values along the sum of one tile product
constexpr int64_t kRowTask = 192;  // output rows per task of the forward

bool supported() {
#if SPHGNN_AVX512
  static const bool yes = [] {
    unsigned a, b, c, d;
    if (!sphgnn::avx512_supported() || !__builtin_cpu_supports("avx512bw") ||
        !__builtin_cpu_supports("avx512vl") || !__get_cpuid_count(7, 0, &a, &b, &c, &d))
      return false;
    if (!((d >> 22) & 1) || !((d >> 24) & 1)) return false;  // AMX-BF16, AMX-TILE
    constexpr long kRequestPermission = 0x1023, kTileData = 18;  // ARCH_REQ_XCOMP_PERM
    return syscall(SYS_arch_prctl, kRequestPermission, kTileData) == 0;
  }();
  return yes && sphgnn::isa() == sphgnn::Isa::kAvx512;  // within sphgnn::limit_isa
#else
  return false;
#endif
}

int64_t round_up(int64_t n, int64_t to) { return (n + to - 1) / to * to; }

#if SPHGNN_AVX512

// Every tile 16 rows of 64 bytes: A (32 bf16), B (16 pairs), C (16 float32).
struct alignas(64) TileConfig {
  uint8_t palette = 1, start = 0, reserved[14] = {};
  uint16_t bytes[16] = {};
  uint8_t rows[16] = {};
  TileConfig() {
    for (int t = 0; t < 8; ++t) {
      bytes[t] = 64;
      rows[t] = kRows;
    }
  }
};

// Tiles in use by this thread for the scope: configured, then released.
struct Tiles {
  AMX_FN Tiles() {
    static const TileConfig config;
    _tile_loadconfig(&config);
  }
  AMX_FN ~Tiles() { _tile_release(); }
};

// C tiles (0 .. NA NB - 1) = sum over `depth` tile products of A tiles (NA of them at a, a_next
// apart; the next step kDepth values on) times B tiles (NB at b, b_next apart; the next step
// b_step on), then stored to c (tile (i, j) at c + i * c_down + j * kLanes).
template <int NA, int NB>
AMX_INLINE void tile_products(const BF16* a, int64_t lda, int64_t a_next, const BF16* b,
                              int64_t ldb, int64_t b_next, int64_t b_step, int64_t depth,
                              float* c, int64_t ldc, int64_t c_down) {
  static_assert(NA >= 1 && NA <= 2 && NB >= 1 && NB <= 2, "at most 4 C tiles");
  _tile_zero(0);
  if constexpr (NB > 1) _tile_zero(1);
  if constexpr (NA > 1) _tile_zero(2);
  if constexpr (NA > 1 && NB > 1) _tile_zero(3);
  for (int64_t d = 0; d < depth; ++d) {
    _tile_loadd(4, a + d * kDepth, lda);
    if constexpr (NA > 1) _tile_loadd(5, a + a_next + d * kDepth, lda);
    _tile_loadd(6, b + d * b_step, ldb);
    if constexpr (NB > 1) _tile_loadd(7, b + b_next + d * b_step, ldb);
    _tile_dpbf16ps(0, 4, 6);
    if constexpr (NB > 1) _tile_dpbf16ps(1, 4, 7);
    if constexpr (NA > 1) _tile_dpbf16ps(2, 5, 6);
    if constexpr (NA > 1 && NB > 1) _tile_dpbf16ps(3, 5, 7);
  }
  _tile_stored(0, c, ldc);
  if constexpr (NB > 1) _tile_stored(1, c + kLanes, ldc);
  if constexpr (NA > 1) _tile_stored(2, c + c_down, ldc);
  if constexpr (NA > 1 && NB > 1) _tile_stored(3, c + c_down + kLanes, ldc);
}

// Every C tile of an [na * 16] x [nb * 16] product, two by two (see tile_products).
AMX_FN void products(const BF16* a, int64_t lda, int64_t a_next, int64_t na, const BF16* b,
                     int64_t ldb, int64_t b_next, int64_t b_step, int64_t nb, int64_t depth,
                     float* c, int64_t ldc, int64_t c_down) {
  for (int64_t i = 0; i < na; i += 2)
    for (int64_t j = 0; j < nb; j += 2) {
      const BF16* ai = a + i * a_next;
      const BF16* bj = b + j * b_next;
      float* cij = c + i * c_down + j * kLanes;
      const bool two_a = i + 1 < na, two_b = j + 1 < nb;
      if (two_a && two_b)
        tile_products<2, 2>(ai, lda, a_next, bj, ldb, b_next, b_step, depth, cij, ldc, c_down);
      else if (two_a)
        tile_products<2, 1>(ai, lda, a_next, bj, ldb, b_next, b_step, depth, cij, ldc, c_down);
      else if (two_b)
        tile_products<1, 2>(ai, lda, a_next, bj, ldb, b_next, b_step, depth, cij, ldc, c_down);
      else
        tile_products<1, 1>(ai, lda, a_next, bj, ldb, b_next, b_step, depth, cij, ldc, c_down);
    }
}

// n bf16 values from src to dst, 16 at a time.
AMX_INLINE void copy_values(const BF16* src, int64_t n, BF16* dst) {
  for (int64_t k = 0; k < n; k += kLanes) {
    const __mmask16 m = sphgnn::first_lanes(n - k);
    _mm256_mask_storeu_epi16(dst + k, m, _mm256_maskz_loadu_epi16(m, src + k));
  }
}

// The n values of rows a and b (nullptr: zeros) as pairs [n][2] at dst.
AMX_INLINE void pair_rows(const BF16* a, const BF16* b, int64_t n, BF16* dst) {
  for (int64_t k = 0; k < n; k += kLanes) {
    const __mmask16 m = sphgnn::first_lanes(n - k);
    const __m512i low = _mm512_cvtepu16_epi32(_mm256_maskz_loadu_epi16(m, a + k));
    const __m512i high = b ? _mm512_cvtepu16_epi32(_mm256_maskz_loadu_epi16(m, b + k))
                           : _mm512_setzero_si512();
    _mm512_mask_storeu_epi32(dst + 2 * k, m, _mm512_or_si512(low, _mm512_slli_epi32(high, 16)));
  }
}

// ---------------------------------------------------------------------------------- forward
// Rows begin .. end - 1 of one class: 16 stencils at a time gathered into a ([16][Kp], zero
// beyond 4 C), times the class's packed weights wp ([Kp / 2][Np][2]) into c ([16][Np]), then
// the bias added and the valid rows and columns stored to out.
AMX_FN void forward_rows(const BF16* x, const int64_t* index, int64_t C, const BF16* wp,
                         int64_t Kp, int64_t Np, const float* bias, float* out, int64_t N,
                         int64_t begin, int64_t end, BF16* a, float* c) {
  for (int64_t r0 = begin; r0 < end; r0 += kRows) {
    const int64_t rows = std::min(kRows, end - r0);
    for (int64_t i = 0; i < rows; ++i)
      for (int64_t s = 0; s < kSlots; ++s)
        copy_values(x + index[(r0 + i) * kSlots + s] * C, C, a + i * Kp + s * C);
    // A: 16 stencils (lda Kp values); B: the n-tile j at 16 pairs on, the next 32 values of the
    // sum 16 pair rows down
    products(a, 2 * Kp, 0, 1, wp, 4 * Np, 2 * kLanes, kDepth * Np, Np / kLanes, Kp / kDepth, c,
             4 * Np, 0);
    for (int64_t i = 0; i < rows; ++i)
      for (int64_t n = 0; n < N; n += kLanes) {
        const __mmask16 m = sphgnn::first_lanes(N - n);
        __m512 v = _mm512_load_ps(c + i * Np + n);
        if (bias) v = _mm512_add_ps(v, _mm512_maskz_loadu_ps(m, bias + n));
        _mm512_mask_storeu_ps(out + (r0 + i) * N + n, m, v);
      }
  }
}

// -------------------------------------------------------------------------- backward weight
// Rows begin .. end - 1 of one class (at most `block`): A = the gradient transposed and rounded
// ([Np][Rp], Rp the rows rounded up to 32, zero beyond), B = their stencils packed by pairs of
// rows ([Rp / 2][Kp][2], zero beyond), their product into part ([Np][Kp]).
AMX_FN void weight_block(const float* grad, const BF16* x, const int64_t* index, int64_t N,
                         int64_t C, int64_t begin, int64_t end, int64_t Np, int64_t Kp,
                         int64_t Rp, BF16* gt, BF16* h, float* part) {
  const int64_t rows = end - begin;
  for (int64_t n = 0; n < N; ++n) {  // the transpose, rows past the block zero
    BF16* column = gt + n * Rp;
    for (int64_t r = 0; r < rows; ++r) column[r] = BF16(grad[(begin + r) * N + n]);
    std::fill(column + rows, column + Rp, BF16(0));
  }
  for (int64_t r = 0; r < rows; r += 2) {
    BF16* pairs = h + r * Kp;  // pair row r / 2: [Kp][2]
    for (int64_t s = 0; s < kSlots; ++s) {
      const BF16* second = r + 1 < rows ? x + index[(begin + r + 1) * kSlots + s] * C : nullptr;
      pair_rows(x + index[(begin + r) * kSlots + s] * C, second, C, pairs + 2 * s * C);
    }
  }
  // the pair rows past the block zero (beyond 4 C every row stays zero)
  std::fill(h + round_up(rows, 2) * Kp, h + Rp * Kp, BF16(0));
  // A: 16 outputs of 32 rows (lda Rp values, the next n-tile 16 outputs down); B: 16 pair rows
  // of 16 inputs (the next k-tile 16 pairs on, the next 32 rows 16 pair rows down)
  products(gt, 2 * Rp, kRows * Rp, Np / kRows, h, 4 * Kp, 2 * kLanes, kDepth * Kp,
           Kp / kLanes, Rp / kDepth, part, 4 * Kp, kRows * Kp);
}

#endif  // SPHGNN_AVX512

void check(bool ok, const char* what) { TORCH_CHECK(ok, "sphgnn: stencil_linear_amx: ", what); }

void check_index(const at::Tensor& index, int64_t classes) {
  check(index.dim() == 1 && index.scalar_type() == at::kLong && index.is_contiguous() &&
            classes > 0 && index.numel() % (kSlots * classes) == 0,
        "index must be a contiguous int64 [4 R] with R divisible by the classes");
}

void check_bf16(const at::Tensor& t, const char* what) {
  check(supported(), "needs a CPU with AMX-BF16 (and the tile state granted)");
  check(t.device().is_cpu() && t.scalar_type() == at::kBFloat16 && t.dim() == 2 &&
            t.is_contiguous(),
        what);
}

constexpr const char* kOutside = "sphgnn: stencil_linear_amx index out of range";

at::Tensor stencil_linear_amx(const at::Tensor& x, const at::Tensor& index,
                              const at::Tensor& weight, const std::optional<at::Tensor>& bias,
                              int64_t classes) {
  check_bf16(x, "x must be a contiguous bfloat16 CPU tensor [M, C]");
  check_index(index, classes);
  check(weight.scalar_type() == at::kFloat && weight.dim() == 2 && weight.is_contiguous() &&
            weight.size(0) % classes == 0 && weight.size(1) == kSlots * x.size(1),
        "weight must be a contiguous float32 [G N, 4 C]");
  const int64_t C = x.size(1), K = kSlots * C, R = index.numel() / kSlots;
  const int64_t N = weight.size(0) / classes, per = R / classes;
  check(!bias || (bias->numel() == classes * N && bias->scalar_type() == at::kFloat),
        "bias must be float32 [G N]");
  auto out = at::empty({R, N}, x.options().dtype(at::kFloat));
#if SPHGNN_AVX512
  const int64_t Kp = round_up(K, kDepth), Np = round_up(N, kLanes);
  const float* w = weight.data_ptr<float>();
  sphgnn::Aligned<BF16> packed(classes * Kp * Np);  // [G][Kp / 2][Np][2], zero beyond K and N
  for (int64_t o = 0; o < classes; ++o)
    for (int64_t n = 0; n < N; ++n)
      for (int64_t k = 0; k < K; ++k)
        packed.data[o * Kp * Np + (k / 2 * Np + n) * 2 + k % 2] = BF16(w[(o * N + n) * K + k]);
  const auto b = bias ? bias->contiguous() : at::Tensor();
  const float* bp = bias ? b.data_ptr<float>() : nullptr;
  const int64_t* idx = index.data_ptr<int64_t>();
  const BF16* xp = x.data_ptr<BF16>();
  float* op = out.data_ptr<float>();
  const int64_t tasks = (per + kRowTask - 1) / kRowTask;
  std::atomic<bool> outside{false};
  at::parallel_for(0, classes * tasks, 1, [&](int64_t first, int64_t last) {
    const Tiles tiles;
    sphgnn::Aligned<BF16> a(kRows * Kp);             // zero beyond 4 C: never written
    sphgnn::Aligned<float> c(kRows * Np, false);
    for (int64_t t = first; t < last; ++t) {
      const int64_t o = t / tasks, begin = o * per + (t % tasks) * kRowTask;
      const int64_t end = std::min(begin + kRowTask, (o + 1) * per);
      if (!sphgnn::indices_inside(idx + begin * kSlots, (end - begin) * kSlots, x.size(0))) {
        outside = true;
        continue;
      }
      forward_rows(xp, idx, C, packed.data + o * Kp * Np, Kp, Np, bp ? bp + o * N : nullptr, op,
                   N, begin, end, a.data, c.data);
    }
  });
  TORCH_CHECK(!outside, kOutside);
#endif
  return out;
}

at::Tensor stencil_linear_amx_backward_weight(const at::Tensor& grad_in, const at::Tensor& x,
                                              const at::Tensor& index, int64_t classes) {
  const auto grad = grad_in.contiguous();
  check_bf16(x, "x must be a contiguous bfloat16 CPU tensor [M, C]");
  check(grad.device().is_cpu() && grad.scalar_type() == at::kFloat && grad.dim() == 2,
        "grad must be a float32 CPU tensor [R, N]");
  check_index(index, classes);
  check(index.numel() == kSlots * grad.size(0), "index must hold 4 rows for each row of grad");
  const int64_t R = grad.size(0), N = grad.size(1), C = x.size(1), K = kSlots * C;
  const int64_t per = R / classes;
  const auto blocking = sphgnn::row_blocks(per);  // summed in order: thread-independent
  const int64_t block = blocking.first, blocks = blocking.second;
  auto out = at::empty({classes * N, K}, grad.options());
#if SPHGNN_AVX512
  const int64_t Kp = round_up(K, kLanes), Np = round_up(N, kRows), Rp = round_up(block, kDepth);
  const float* g = grad.data_ptr<float>();
  const BF16* xp = x.data_ptr<BF16>();
  const int64_t* idx = index.data_ptr<int64_t>();
  sphgnn::Aligned<float> parts(classes * blocks * Np * Kp, false);  // [G][block][Np][Kp]
  std::atomic<bool> outside{false};
  at::parallel_for(0, classes * blocks, 1, [&](int64_t first, int64_t last) {
    const Tiles tiles;
    sphgnn::Aligned<BF16> gt(Np * Rp), h(Rp * Kp);  // zero beyond N and 4 C: never written
    for (int64_t t = first; t < last; ++t) {
      const int64_t o = t / blocks, begin = o * per + (t % blocks) * block;
      const int64_t end = std::min(begin + block, (o + 1) * per);
      if (!sphgnn::indices_inside(idx + begin * kSlots, (end - begin) * kSlots, x.size(0))) {
        outside = true;
        continue;
      }
      weight_block(g, xp, idx, N, C, begin, end, Np, Kp, Rp, gt.data, h.data,
                   parts.data + t * Np * Kp);
    }
  });
  TORCH_CHECK(!outside, kOutside);
  float* op = out.data_ptr<float>();
  at::parallel_for(0, classes * N, 16, [&](int64_t first, int64_t last) {
    for (int64_t on = first; on < last; ++on) {
      const int64_t o = on / N, n = on % N;
      for (int64_t k = 0; k < K; ++k)
        op[on * K + k] =
            sphgnn::in_order_sum(parts.data + (o * blocks * Np + n) * Kp + k, blocks, Np * Kp);
    }
  });
#endif
  return out;
}

}  // namespace

TORCH_LIBRARY_FRAGMENT(sphgnn, m) {
  m.def("stencil_linear_amx_supported() -> bool", &supported);
  m.def(
      "stencil_linear_amx(Tensor x, Tensor index, Tensor weight, Tensor? bias, int classes) -> "
      "Tensor");
  m.def(
      "stencil_linear_amx_backward_weight(Tensor grad, Tensor x, Tensor index, int classes) -> "
      "Tensor");
}

TORCH_LIBRARY_IMPL(sphgnn, CPU, m) {
  m.impl("stencil_linear_amx", &stencil_linear_amx);
  m.impl("stencil_linear_amx_backward_weight", &stencil_linear_amx_backward_weight);
}
