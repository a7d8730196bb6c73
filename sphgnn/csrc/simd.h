// What sphgnn's CPU kernel files share: the index check of the rows a task reads, aligned
// buffers, the weight gradients' blocks, and which vector instruction set the kernels run
// (checked at run time: the build flags stay generic; vec16.h holds the vectors).
#pragma once

#include <c10/util/BFloat16.h>

#include <algorithm>
#include <atomic>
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

// The vector instruction sets of the kernels (vec16.h), narrowest first.
enum class Isa : int { kScalar = 0, kAvx2 = 1, kAvx512 = 2 };

// The widest this CPU runs: AVX-512F, else AVX2 with FMA, else none (scalar loops).
inline Isa cpu_isa() {
#if SPHGNN_AVX512
  static const Isa widest = avx512_supported() ? Isa::kAvx512
                            : __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")
                                ? Isa::kAvx2
                                : Isa::kScalar;
  return widest;
#else
  return Isa::kScalar;
#endif
}

// The widest the kernels may take (sphgnn::limit_isa: sphgnn.backend.kernel_isa).
inline std::atomic<int>& isa_limit() {
  static std::atomic<int> limit{int(Isa::kAvx512)};
  return limit;
}

// The instruction set the kernels run: the CPU's widest, within the limit.
inline Isa isa() {
  return Isa(std::min(int(cpu_isa()), isa_limit().load(std::memory_order_relaxed)));
}

#if SPHGNN_AVX512
// The first min(n, 16) lanes of a vector.
AVX512_INLINE __mmask16 first_lanes(int64_t n) {
  return n >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << n) - 1u);
}
#endif

}  // namespace sphgnn
