# Matterport3D as in the paper: 512x1024, {MR 6, TR 2}, max depth 16 m.
# --set data.root=/data/matterport3d data.train_split=matterport3d_train.txt
#       data.val_split=matterport3d_val.txt data.test_split=matterport3d_test.txt
base: 3d60.yaml
data:
  dataset: matterport3d
  height: 512
  width: 1024
  max_depth: 16.0
model:
  mr: 6
