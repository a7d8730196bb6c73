// sphgnn's kernels compiled for AVX2 with FMA: vec16.h's vectors as two halves of 8 lanes,
// as sphgnn::avx2 (ops.cpp calls the set the CPU runs).
#include "simd.h"

#define SPHGNN_SIMD_NS avx2
#define SPHGNN_SIMD (SPHGNN_AVX512 ? 1 : 0)

#include "cpu_kernels_impl.h"
#include "stencil_linear_impl.h"
