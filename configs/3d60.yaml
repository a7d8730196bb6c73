# 3D60 (360D) as in the paper: 256x512, {MR 5, TR 2}, max depth 10 m, the full-width network.
# Point it at your copy: --set data.root=/data/3d60 data.train_split=3d60_train.txt
#                              data.val_split=3d60_val.txt data.test_split=3d60_test.txt
data:
  dataset: 3d60
  height: 256
  width: 512
  max_depth: 10.0
  rotation_degrees: 0   # level training, as the paper (yaw and flip only): the datasets are level
model:
  mr: 5
  tr: 2
  width: 1.0
  num_pools: 5
  kernel: oriented      # one weight set per triangle orientation (the paper's: mesh)
  labelling: north      # north-aligned slot frames (the paper's: canonical)
  interpolation: smooth # output interpolated across faces (the paper's: nearest)
train:
  epochs: 40
  batch_size: 4
  lr: 4.0e-4
  scheduler: none
  val_limit: 200
