// sphgnn's kernels compiled without vector instructions: the scalar loops (every CPU),
// as sphgnn::scalar (ops.cpp calls the set the CPU runs).
#include "simd.h"

#define SPHGNN_SIMD_NS scalar
#define SPHGNN_SIMD 0

#include "cpu_kernels_impl.h"
#include "stencil_linear_impl.h"
