// Vectors of 16 float32 lanes for one instruction set, chosen by the file that includes this
// header (isa_avx512.cpp, isa_avx2.cpp): one __m512 on AVX-512F, two __m256 on AVX2 with FMA.
// The vector kernels (cpu_kernels_impl.h, stencil_linear_impl.h) are written once against it,
// with the same 16-lane layouts on both, so that both compute the same sums in the same order:
// their results agree to the bit.
//
// Before including it: SPHGNN_SIMD (2: AVX-512F, 1: AVX2) and SPHGNN_SIMD_NS, the instruction
// set's namespace (sphgnn::avx512, sphgnn::avx2: each file's functions its own). The kernels'
// functions carry its `target` attribute as SIMD_FN or SIMD_INLINE (the build flags stay
// generic; ops.cpp checks the CPU at run time, sphgnn::isa()).
#pragma once

#include <c10/util/BFloat16.h>
#include <immintrin.h>

#include <cstdint>

#include "simd.h"

#if SPHGNN_SIMD == 2
#define SPHGNN_SIMD_TARGET "avx512f"
#else
#define SPHGNN_SIMD_TARGET "avx2,fma"
#endif
#define SIMD_FN __attribute__((target(SPHGNN_SIMD_TARGET)))
#define SIMD_INLINE __attribute__((target(SPHGNN_SIMD_TARGET), always_inline)) inline

namespace sphgnn {
namespace SPHGNN_SIMD_NS {

using BF16 = c10::BFloat16;

#if SPHGNN_SIMD == 2
constexpr int kRegisters = 32;  // vector registers of the instruction set
constexpr int kVectorRegisters = 1;  // registers a Vec takes
constexpr bool kHalves = false;  // whether a Vec's low 8 lanes can run alone, at half the cost

struct Vec {
  __m512 v;
};
struct Cmp {  // a lane-wise condition
  __mmask16 m;
};

SIMD_INLINE __mmask16 mask_of(int64_t n) { return first_lanes(n < 0 ? 0 : n); }
SIMD_INLINE Vec zero() { return {_mm512_setzero_ps()}; }
SIMD_INLINE Vec set1(float a) { return {_mm512_set1_ps(a)}; }
SIMD_INLINE Vec load(const float* p) { return {_mm512_load_ps(p)}; }  // 64-byte aligned
SIMD_INLINE Vec loadu(const float* p) { return {_mm512_loadu_ps(p)}; }
SIMD_INLINE void store(float* p, Vec a) { _mm512_store_ps(p, a.v); }  // 64-byte aligned
SIMD_INLINE void storeu(float* p, Vec a) { _mm512_storeu_ps(p, a.v); }
SIMD_INLINE Vec add(Vec a, Vec b) { return {_mm512_add_ps(a.v, b.v)}; }
SIMD_INLINE Vec sub(Vec a, Vec b) { return {_mm512_sub_ps(a.v, b.v)}; }
SIMD_INLINE Vec mul(Vec a, Vec b) { return {_mm512_mul_ps(a.v, b.v)}; }
SIMD_INLINE Vec fmadd(Vec a, Vec b, Vec c) { return {_mm512_fmadd_ps(a.v, b.v, c.v)}; }
SIMD_INLINE Vec fmadd_low(Vec a, Vec b, Vec c) { return fmadd(a, b, c); }
SIMD_INLINE Vec max(Vec a, Vec b) { return {_mm512_max_ps(a.v, b.v)}; }
SIMD_INLINE Cmp first(int64_t n) { return {mask_of(n)}; }
SIMD_INLINE Cmp greater(Vec a, Vec b) { return {_mm512_cmp_ps_mask(a.v, b.v, _CMP_GT_OQ)}; }
SIMD_INLINE Cmp is_nan(Vec a) { return {_mm512_cmp_ps_mask(a.v, a.v, _CMP_UNORD_Q)}; }
SIMD_INLINE Cmp either(Cmp a, Cmp b) { return {__mmask16(a.m | b.m)}; }
SIMD_INLINE Cmp but_not(Cmp a, Cmp b) { return {__mmask16(a.m & ~b.m)}; }
SIMD_INLINE Vec select(Cmp c, Vec yes, Vec no) { return {_mm512_mask_mov_ps(no.v, c.m, yes.v)}; }
// a + b in the first min(n, 16) lanes, a in the others (never contracted with a product of b's).
SIMD_INLINE Vec add_first(Vec a, Vec b, int64_t n) {
  return {_mm512_mask_add_ps(a.v, mask_of(n), a.v, b.v)};
}

// The first min(n, 16) lanes from p, the others zero (and not read).
SIMD_INLINE Vec loadu(const float* p, int64_t n) { return {_mm512_maskz_loadu_ps(mask_of(n), p)}; }
SIMD_INLINE Vec loadu(const BF16* p, int64_t n) {
  const __mmask16 m = mask_of(n);
  __m256i half;
  if (m == 0xFFFF) {
    half = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p));
  } else {  // a tail: only the lanes in m are read
    alignas(32) uint16_t part[16] = {0};
    for (int i = 0; i < 16; ++i)
      if ((m >> i) & 1) part[i] = reinterpret_cast<const uint16_t*>(p)[i];
    half = _mm256_load_si256(reinterpret_cast<const __m256i*>(part));
  }
  return {_mm512_castsi512_ps(_mm512_slli_epi32(_mm512_cvtepu16_epi32(half), 16))};
}

// The first min(n, 16) lanes of a to p: float32 as they are, bfloat16 rounded to nearest even
// (NaN as 0x7FC0) as c10::BFloat16 rounds, so a value stored here is the one a scalar loop
// would store.
SIMD_INLINE void storeu(float* p, Vec a, int64_t n) { _mm512_mask_storeu_ps(p, mask_of(n), a.v); }
SIMD_INLINE void storeu(BF16* p, Vec a, int64_t n) {
  const __m512i bits = _mm512_castps_si512(a.v);
  const __m512i odd = _mm512_and_si512(_mm512_srli_epi32(bits, 16), _mm512_set1_epi32(1));
  __m512i top = _mm512_srli_epi32(
      _mm512_add_epi32(bits, _mm512_add_epi32(odd, _mm512_set1_epi32(0x7FFF))), 16);
  top = _mm512_mask_mov_epi32(top, _mm512_cmp_ps_mask(a.v, a.v, _CMP_UNORD_Q),
                              _mm512_set1_epi32(0x7FC0));
  _mm512_mask_cvtepi32_storeu_epi16(p, mask_of(n), top);
}

// storeu for lanes that hold values loadu widened (a maximum, a selection): bit for bit, NaN
// payloads included.
SIMD_INLINE void store_loaded(float* p, Vec a, int64_t n) { storeu(p, a, n); }
SIMD_INLINE void store_loaded(BF16* p, Vec a, int64_t n) {
  _mm512_mask_cvtepi32_storeu_epi16(p, mask_of(n),
                                    _mm512_srli_epi32(_mm512_castps_si512(a.v), 16));
}

// The first min(n, 16) lanes, small whole numbers (0 .. 255), as bytes.
SIMD_INLINE void store_bytes(uint8_t* p, Vec a, int64_t n) {
  _mm512_mask_cvtepi32_storeu_epi8(p, mask_of(n), _mm512_cvttps_epi32(a.v));
}

#else  // AVX2 with FMA: two halves of 8 lanes
constexpr int kRegisters = 16;
constexpr int kVectorRegisters = 2;
constexpr bool kHalves = true;

struct Vec {
  __m256 lo, hi;
};
struct Cmp {  // each lane all ones or all zeros
  __m256 lo, hi;
};

SIMD_INLINE Vec zero() { return {_mm256_setzero_ps(), _mm256_setzero_ps()}; }
SIMD_INLINE Vec set1(float a) { return {_mm256_set1_ps(a), _mm256_set1_ps(a)}; }
SIMD_INLINE Vec load(const float* p) { return {_mm256_load_ps(p), _mm256_load_ps(p + 8)}; }
SIMD_INLINE Vec loadu(const float* p) { return {_mm256_loadu_ps(p), _mm256_loadu_ps(p + 8)}; }
SIMD_INLINE void store(float* p, Vec a) {
  _mm256_store_ps(p, a.lo);
  _mm256_store_ps(p + 8, a.hi);
}
SIMD_INLINE void storeu(float* p, Vec a) {
  _mm256_storeu_ps(p, a.lo);
  _mm256_storeu_ps(p + 8, a.hi);
}
SIMD_INLINE Vec add(Vec a, Vec b) { return {_mm256_add_ps(a.lo, b.lo), _mm256_add_ps(a.hi, b.hi)}; }
SIMD_INLINE Vec sub(Vec a, Vec b) { return {_mm256_sub_ps(a.lo, b.lo), _mm256_sub_ps(a.hi, b.hi)}; }
SIMD_INLINE Vec mul(Vec a, Vec b) { return {_mm256_mul_ps(a.lo, b.lo), _mm256_mul_ps(a.hi, b.hi)}; }
SIMD_INLINE Vec fmadd(Vec a, Vec b, Vec c) {
  return {_mm256_fmadd_ps(a.lo, b.lo, c.lo), _mm256_fmadd_ps(a.hi, b.hi, c.hi)};
}
// fmadd in the low 8 lanes; the others c's (b's high half is not used: its load is dropped).
SIMD_INLINE Vec fmadd_low(Vec a, Vec b, Vec c) { return {_mm256_fmadd_ps(a.lo, b.lo, c.lo), c.hi}; }
SIMD_INLINE Vec max(Vec a, Vec b) { return {_mm256_max_ps(a.lo, b.lo), _mm256_max_ps(a.hi, b.hi)}; }
SIMD_INLINE Cmp first(int64_t n) {
  const __m256i count = _mm256_set1_epi32(int(n < 0 ? 0 : n > 16 ? 16 : n));
  return {_mm256_castsi256_ps(_mm256_cmpgt_epi32(count, _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7))),
          _mm256_castsi256_ps(
              _mm256_cmpgt_epi32(count, _mm256_setr_epi32(8, 9, 10, 11, 12, 13, 14, 15)))};
}
SIMD_INLINE Cmp greater(Vec a, Vec b) {
  return {_mm256_cmp_ps(a.lo, b.lo, _CMP_GT_OQ), _mm256_cmp_ps(a.hi, b.hi, _CMP_GT_OQ)};
}
SIMD_INLINE Cmp is_nan(Vec a) {
  return {_mm256_cmp_ps(a.lo, a.lo, _CMP_UNORD_Q), _mm256_cmp_ps(a.hi, a.hi, _CMP_UNORD_Q)};
}
SIMD_INLINE Cmp either(Cmp a, Cmp b) {
  return {_mm256_or_ps(a.lo, b.lo), _mm256_or_ps(a.hi, b.hi)};
}
SIMD_INLINE Cmp but_not(Cmp a, Cmp b) {
  return {_mm256_andnot_ps(b.lo, a.lo), _mm256_andnot_ps(b.hi, a.hi)};
}
SIMD_INLINE Vec select(Cmp c, Vec yes, Vec no) {
  return {_mm256_blendv_ps(no.lo, yes.lo, c.lo), _mm256_blendv_ps(no.hi, yes.hi, c.hi)};
}
SIMD_INLINE Vec add_first(Vec a, Vec b, int64_t n) {
  // b's other lanes as -0 first (a + -0 is a, bit for bit): no product contracted into the add
  const Cmp m = first(n);
  const __m256 none = _mm256_set1_ps(-0.f);
  return {_mm256_add_ps(a.lo, _mm256_blendv_ps(none, b.lo, m.lo)),
          _mm256_add_ps(a.hi, _mm256_blendv_ps(none, b.hi, m.hi))};
}

// The first n (0 .. 8) lanes of a half from p, the others zero (and not read): a whole load
// where the half is full, a masked one only where it is partial.
SIMD_INLINE __m256 load_half(const float* p, int64_t n) {
  if (n >= 8) return _mm256_loadu_ps(p);
  if (n <= 0) return _mm256_setzero_ps();
  return _mm256_maskload_ps(p, _mm256_castps_si256(first(n).lo));
}

SIMD_INLINE Vec loadu(const float* p, int64_t n) { return {load_half(p, n), load_half(p + 8, n - 8)}; }

// 16 bfloat16 bit patterns widened to float32 lanes.
SIMD_INLINE Vec widen(__m256i half) {
  const __m256i lo = _mm256_cvtepu16_epi32(_mm256_castsi256_si128(half));
  const __m256i hi = _mm256_cvtepu16_epi32(_mm256_extracti128_si256(half, 1));
  return {_mm256_castsi256_ps(_mm256_slli_epi32(lo, 16)),
          _mm256_castsi256_ps(_mm256_slli_epi32(hi, 16))};
}

SIMD_INLINE Vec loadu(const BF16* p, int64_t n) {
  if (n >= 16) return widen(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(p)));
  alignas(32) uint16_t part[16] = {0};  // a tail: only its n lanes are read
  for (int64_t i = 0; i < n; ++i) part[i] = reinterpret_cast<const uint16_t*>(p)[i];
  return widen(_mm256_load_si256(reinterpret_cast<const __m256i*>(part)));
}

// The first n (0 .. 8) lanes of a half to p, by whole stores of 4, 2 and 1 lanes: AVX2's masked
// store (vmaskmovps) takes about 10 cycles on AMD's Zen 2, these a cycle or two.
SIMD_INLINE void store_half(float* p, __m256 a, int64_t n) {
  if (n >= 8) return _mm256_storeu_ps(p, a);
  __m128 q = _mm256_castps256_ps128(a);
  if (n >= 4) {
    _mm_storeu_ps(p, q);
    q = _mm256_extractf128_ps(a, 1);
    p += 4;
    n -= 4;
  }
  if (n >= 2) {
    _mm_storel_pi(reinterpret_cast<__m64*>(p), q);
    q = _mm_movehl_ps(q, q);
    p += 2;
    n -= 2;
  }
  if (n >= 1) _mm_store_ss(p, q);
}

SIMD_INLINE void storeu(float* p, Vec a, int64_t n) {
  store_half(p, a.lo, n);
  if (n > 8) store_half(p + 8, a.hi, n - 8);
}

// The upper halves of 16 lanes (each below 2^16) as 16 uint16 values, lanes in order, to p (its
// first min(n, 16)).
SIMD_INLINE void store_halves(BF16* p, __m256i lo, __m256i hi, int64_t n) {
  const __m256i packed = _mm256_permute4x64_epi64(_mm256_packus_epi32(lo, hi), 0xD8);
  if (n >= 16) return _mm256_storeu_si256(reinterpret_cast<__m256i*>(p), packed);
  alignas(32) uint16_t part[16];
  _mm256_store_si256(reinterpret_cast<__m256i*>(part), packed);
  for (int64_t i = 0; i < n; ++i) reinterpret_cast<uint16_t*>(p)[i] = part[i];
}

// Rounded to nearest even, NaN as 0x7FC0: the bfloat16 bits in each lane's low half.
SIMD_INLINE __m256i rounded(__m256 v) {
  const __m256i bits = _mm256_castps_si256(v);
  const __m256i odd = _mm256_and_si256(_mm256_srli_epi32(bits, 16), _mm256_set1_epi32(1));
  const __m256i top = _mm256_srli_epi32(
      _mm256_add_epi32(bits, _mm256_add_epi32(odd, _mm256_set1_epi32(0x7FFF))), 16);
  return _mm256_blendv_epi8(top, _mm256_set1_epi32(0x7FC0),
                            _mm256_castps_si256(_mm256_cmp_ps(v, v, _CMP_UNORD_Q)));
}

SIMD_INLINE void storeu(BF16* p, Vec a, int64_t n) {
  store_halves(p, rounded(a.lo), rounded(a.hi), n);
}

SIMD_INLINE void store_loaded(float* p, Vec a, int64_t n) { storeu(p, a, n); }
SIMD_INLINE void store_loaded(BF16* p, Vec a, int64_t n) {
  store_halves(p, _mm256_srli_epi32(_mm256_castps_si256(a.lo), 16),
               _mm256_srli_epi32(_mm256_castps_si256(a.hi), 16), n);
}

SIMD_INLINE void store_bytes(uint8_t* p, Vec a, int64_t n) {
  alignas(32) int32_t part[16];
  _mm256_store_si256(reinterpret_cast<__m256i*>(part), _mm256_cvttps_epi32(a.lo));
  _mm256_store_si256(reinterpret_cast<__m256i*>(part + 8), _mm256_cvttps_epi32(a.hi));
  for (int64_t i = 0; i < (n < 16 ? n : 16); ++i) p[i] = uint8_t(part[i]);
}
#endif

}  // namespace SPHGNN_SIMD_NS
}  // namespace sphgnn
