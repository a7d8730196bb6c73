# The default: synthetic indoor panoramas, a CPU-sized SphereDepth that trains in minutes on 2 cores.
# 64x128 panoramas are spherical resolution 5 (Table 1) = MR 4 + TR 1; three pools fit MR 4.
# The kernel keeps one weight set per triangle orientation on north-aligned slot frames, and the
# output is interpolated across faces: the winners of docs/results.md. Width 0.3 costs 0.9x the
# FLOPs of the equirectangular baseline (synthetic_equirect.yaml). Training turns each panorama by a
# random 3-D rotation of up to 20 degrees, for cameras that are not level: it keeps level accuracy
# within the paired spread of level training and wins 10 and 20 degree tilts (docs/results.md).
data:
  dataset: synthetic
  height: 64
  width: 128
  max_depth: 16.0
  synthetic_sizes: [400, 40, 40]
  rotation_degrees: 20
model:
  mr: 4
  tr: 1
  width: 0.3
  num_pools: 3
  kernel: oriented
  labelling: north
  interpolation: smooth
train:
  epochs: 12
  batch_size: 4
  lr: 4.0e-4
  scheduler: cosine
