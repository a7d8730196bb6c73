# What scripts/results.py trains and evaluates for docs/results.md (synthetic scenes, CPU, about an
# hour on 2 cores). Every run: the config named, the budget overrides, its own overrides, the seed.
# main: every seed; `role: ours` is compared with every `role: baseline` (2-D models at equal or
# higher FLOPs). ablations: the first seed; the first row of each group is its reference.
budget: [train.epochs=12]
title: "Results: does learning on the sphere pay off?"
seeds: [0, 1, 2]
main:
  "SphereDepth, oriented kernel, north frames (MR 4, TR 1, width 0.3)":
    {config: synthetic.yaml, role: ours}
  "Equirect UNet, zero padding (width 1/6)":
    {config: synthetic_equirect.yaml, role: baseline}
  "Equirect UNet, circular padding (width 1/6)":
    {config: synthetic_equirect.yaml, set: [model.padding=circular], role: baseline}
  "Packed 2-D control, 2x2 pixel_unshuffle, circular (width 0.32)":
    {config: synthetic_equirect.yaml, set: [model.pack=2, model.width=0.32, model.padding=circular], role: baseline}
  "SphereDepth as ours, smooth unpooling (a candidate)":
    {config: synthetic.yaml, set: [model.unpool=smooth], role: reference}
ablations:
  "Kernel x slot labelling (MR 3, TR 2, width 0.25)":
    "paper: shared weights, canonical":
      {config: synthetic.yaml, set: [model.mr=3, model.tr=2, model.width=0.25, model.kernel=mesh, model.labelling=canonical]}
    "shared weights, native":
      {config: synthetic.yaml, set: [model.mr=3, model.tr=2, model.width=0.25, model.kernel=mesh, model.labelling=native]}
    "shared weights, north":
      {config: synthetic.yaml, set: [model.mr=3, model.tr=2, model.width=0.25, model.kernel=mesh, model.labelling=north]}
    "oriented, native":
      {config: synthetic.yaml, set: [model.mr=3, model.tr=2, model.width=0.25, model.kernel=oriented, model.labelling=native]}
    "oriented, canonical":
      {config: synthetic.yaml, set: [model.mr=3, model.tr=2, model.width=0.25, model.kernel=oriented, model.labelling=canonical]}
    "oriented, north":
      {config: synthetic.yaml, set: [model.mr=3, model.tr=2, model.width=0.25, model.kernel=oriented, model.labelling=north]}
    "SubdivNet (rotation-invariant), north":
      {config: synthetic.yaml, set: [model.mr=3, model.tr=2, model.width=0.25, model.kernel=subdivnet, model.labelling=north]}
  "The default against the paper's kernel (MR 4, TR 1, width 0.3)":
    "oriented, north (the default)": {config: synthetic.yaml}
    "paper: shared weights, canonical": {config: synthetic.yaml, set: [model.kernel=mesh, model.labelling=canonical]}
  "Tried to close the gap to the best 2-D baseline (MR 4, TR 1, width 0.3)":
    "the default": {config: synthetic.yaml}
    "4 pools (the level-0 stage added; 1.02x the equirect UNet's FLOPs)": {config: synthetic.yaml, set: [model.num_pools=4]}
    "smooth unpooling (MeshUnpool smooth)": {config: synthetic.yaml, set: [model.unpool=smooth]}
