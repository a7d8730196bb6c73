# Ablation on 3D60 (paper Tables 2-4): the default {MR 5, TR 2} log-loss model with one change.
base: 3d60.yaml
model: {kernel: subdivnet}
