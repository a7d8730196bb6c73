// sphgnn's kernels compiled for AVX-512F: vec16.h's vectors as one register,
// as sphgnn::avx512 (ops.cpp calls the set the CPU runs).
#include "simd.h"

#define SPHGNN_SIMD_NS avx512
#define SPHGNN_SIMD (SPHGNN_AVX512 ? 2 : 0)

#include "cpu_kernels_impl.h"
#include "stencil_linear_impl.h"
