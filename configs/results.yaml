# What scripts/results.py trains and evaluates for docs/results.md (synthetic scenes, CPU).
# Every run: the config named, the budget overrides, then its own overrides and the seed.
budget: [train.epochs=10]
seeds: [0, 1, 2]            # for the main comparison; ablations use the first seed only
main:
  SphereDepth: {config: synthetic.yaml}
  Equirect UNet: {config: synthetic_equirect.yaml}
ablations:
  kernel:
    ours (MeshConv): {config: synthetic.yaml}
    SubdivNet: {config: synthetic.yaml, set: [model.kernel=subdivnet]}
  labelling:
    canonical: {config: synthetic.yaml}
    native: {config: synthetic.yaml, set: [model.labelling=native]}
  loss:
    log: {config: synthetic.yaml}
    abs: {config: synthetic.yaml, set: [loss.kind=abs]}
    berhu: {config: synthetic.yaml, set: [loss.kind=berhu]}
  resolution:
    "MR 3, TR 1": {config: synthetic.yaml, set: [model.tr=1]}
    "MR 3, TR 2": {config: synthetic.yaml}
    "MR 4, TR 1": {config: synthetic.yaml, set: [model.mr=4, model.tr=1]}
