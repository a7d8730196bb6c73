// The AVX-512 code paths of sphgnn's CPU kernels: compiled for AVX-512F through `target`
// attributes (the build flags stay generic) and taken only where the CPU has it (a runtime check).
#pragma once

#include <cstdint>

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
#endif

}  // namespace sphgnn
