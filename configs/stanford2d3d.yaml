# Stanford2D3D as in the paper: fine-tuned from a Matterport3D model; official fold 1 by area
# (no list needed; or --set data.train_split=... data.test_split=...). --set data.root=/data/stanford2d3d
base: matterport3d.yaml
data:
  dataset: stanford2d3d
train:
  init_from: runs/matterport3d/best.pt
  epochs: 20
