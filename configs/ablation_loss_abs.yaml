# Ablation on 3D60 (paper Tables 2-4): the paper's {MR 5, TR 2} log-loss model (its shared-weight
# kernel on canonical frames, faceted output) with one change.
base: 3d60.yaml
loss: {kind: abs}
model: {kernel: mesh, labelling: canonical, interpolation: nearest}
