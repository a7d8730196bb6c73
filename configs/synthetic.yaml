# The default: synthetic indoor panoramas, a CPU-sized SphereDepth that trains in minutes on 2 cores.
# 64x128 panoramas are spherical resolution 5 (Table 1) = MR 3 + TR 2; three pools fit MR 3.
data:
  dataset: synthetic
  height: 64
  width: 128
  max_depth: 16.0
  synthetic_sizes: [400, 40, 40]
model:
  mr: 3
  tr: 2
  width: 0.25
  num_pools: 3
train:
  epochs: 30
  batch_size: 4
  lr: 4.0e-4
  scheduler: cosine
