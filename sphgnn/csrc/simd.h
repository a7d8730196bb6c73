// What sphgnn's CPU kernel files share: the index check of the rows a task reads, aligned
// buffers, and the AVX-512 code paths, compiled for AVX-512F through `target` attributes (the
// build flags stay generic) and taken only where the CPU has it (a runtime check).
#pragma once

#include <c10/util/BFloat16.h>

#include <algorithm>
#include <cstdint>
#include <memory>
#include <utility>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define SPHGNN_AVX512 1
#include <immintrin.h>
#define AVX512_FN __attribute__((target("avx512f")))
#define AVX512_INLINE __attribute__((target("avx512f"), always_inline)) inline
#define UNROLL _Pragma("GCC unroll 32")
#else
#define SPHGNN_AVX512 0
#endif

namespace sphgnn {

// Whether the `count` entries of idx lie in [0, sources): each parallel task checks the rows it
// is about to read (the check in the parallel loop, not in a serial pass of its own).
inline bool indices_inside(const int64_t* idx, int64_t count, int64_t sources) {
  bool all = true;
  for (int64_t p = 0; p < count; ++p) all &= idx[p] >= 0 && idx[p] < sources;
  return all;
}

// A buffer of `size` values of T (zeroed unless told) and its first 64-byte aligned element.
template <typename T>
struct Aligned {
  static constexpr int64_t kAlign = 64 / sizeof(T);
  std::unique_ptr<T[]> buffer;
  T* data;
  explicit Aligned(int64_t size, bool zeroed = true) : buffer(new T[size + kAlign]) {
    const auto offset = reinterpret_cast<uintptr_t>(buffer.get()) / sizeof(T) % kAlign;
    data = buffer.get() + (kAlign - offset) % kAlign;
    if (zeroed) std::fill_n(data, size, T(0));
  }
};

// The weight gradients' fixed blocks of a class's `rows` rows, {rows a block, blocks}: at
// least 256 rows a block, at most 32 blocks. Each block's partial sums are added in order, so
// the gradient does not depend on the number of threads.
inline std::pair<int64_t, int64_t> row_blocks(int64_t rows) {
  const int64_t block = std::max<int64_t>(256, (rows + 31) / 32);
  return {block, std::max<int64_t>(1, (rows + block - 1) / block)};
}

// The sum of the `count` blocks' partial sums first[0], first[stride], ..., added in order.
inline float in_order_sum(const float* first, int64_t count, int64_t stride) {
  float sum = 0.f;
  for (int64_t block = 0; block < count; ++block) sum += first[block * stride];
  return sum;
}

inline bool avx512_supported() {
#if SPHGNN_AVX512
  static const bool yes = __builtin_cpu_supports("avx512f");
  return yes;
#else
  return false;
#endif
}

#if SPHGNN_AVX512
// The first min(n, 16) lanes of a vector.
AVX512_INLINE __mmask16 first_lanes(int64_t n) {
  return n >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << n) - 1u);
}

// 16 values as float32 lanes, those outside m zero (and not read).
AVX512_INLINE __m512 load16(const float* p, __mmask16 m) { return _mm512_maskz_loadu_ps(m, p); }

AVX512_INLINE __m512 load16(const c10::BFloat16* p, __mmask16 m) {
  __m256i half;
  if (m == 0xFFFF) {
    half = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p));
  } else {  // a tail: only the lanes in m are read
    alignas(32) uint16_t part[16] = {0};
    for (int i = 0; i < 16; ++i)
      if ((m >> i) & 1) part[i] = reinterpret_cast<const uint16_t*>(p)[i];
    half = _mm256_load_si256(reinterpret_cast<const __m256i*>(part));
  }
  return _mm512_castsi512_ps(_mm512_slli_epi32(_mm512_cvtepu16_epi32(half), 16));
}

// The lanes m of v to p: float32 as they are, bfloat16 rounded to nearest even (NaN as 0x7FC0)
// as c10::BFloat16 rounds, so a value stored here is the one a scalar loop would store.
AVX512_INLINE void store16(float* p, __mmask16 m, __m512 v) { _mm512_mask_storeu_ps(p, m, v); }

AVX512_INLINE void store16(c10::BFloat16* p, __mmask16 m, __m512 v) {
  const __m512i bits = _mm512_castps_si512(v);
  const __m512i odd = _mm512_and_si512(_mm512_srli_epi32(bits, 16), _mm512_set1_epi32(1));
  __m512i top = _mm512_srli_epi32(
      _mm512_add_epi32(bits, _mm512_add_epi32(odd, _mm512_set1_epi32(0x7FFF))), 16);
  top = _mm512_mask_mov_epi32(top, _mm512_cmp_ps_mask(v, v, _CMP_UNORD_Q),
                              _mm512_set1_epi32(0x7FC0));
  _mm512_mask_cvtepi32_storeu_epi16(p, m, top);
}

// store16 for lanes that hold values load16 widened (a maximum, a selection): bit for bit,
// NaN payloads included.
AVX512_INLINE void store16_loaded(float* p, __mmask16 m, __m512 v) { store16(p, m, v); }

AVX512_INLINE void store16_loaded(c10::BFloat16* p, __mmask16 m, __m512 v) {
  _mm512_mask_cvtepi32_storeu_epi16(p, m, _mm512_srli_epi32(_mm512_castps_si512(v), 16));
}
#endif

}  // namespace sphgnn
