# Ablation on 3D60 (paper Tables 2-4): the paper's model (3d60_paper.yaml) with one change.
base: 3d60_paper.yaml
loss: {kind: abs}
