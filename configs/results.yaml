# What scripts/results.py trains and evaluates for docs/results.md (synthetic scenes, CPU; about 6
# minutes a 64x128 run on 2 cores; resumable across sessions: every finished run's results are kept in
# docs/results/runs/). Every run: the config named, the budget overrides, its own overrides, the
# seed; rows that share a seed share its scene set and are compared pairwise (studies/paired.py).
# main: every seed, trained seed by seed; each `role: ours` row is compared with every
# `role: baseline` (2-D models at equal or higher FLOPs). tilts: the test split evaluated again
# with the camera turned by each angle about a random horizontal axis. ablations: groups trained in
# the order listed (what the verdicts need first), on their own seeds, each row compared pairwise
# with the group's first.
# The budget trains level (data.rotation_degrees=0) unless a row says otherwise: the default,
# rotation-augmented since the study found it serves tilted cameras best, has its own group below.
budget: [train.epochs=12, data.rotation_degrees=0]
title: "Results: does learning on the sphere pay off?"
seeds: [0, 1, 2, 3, 4]
tilts: [10, 20]
main:
  "SphereDepth, oriented kernel, north frames (MR 4, TR 1, width 0.3)":
    {config: synthetic.yaml, role: ours}
  "Equirect UNet, circular padding (width 1/6)":
    {config: synthetic_equirect.yaml, set: [model.padding=circular], role: baseline}
  "Fusion: equirect UNet + SphereDepth encoder, exchange both ways, grid head (widths 0.12 / 0.2)":
    {config: synthetic_fusion.yaml, role: ours}
  "Fusion: SphereDepth UNet + equirect encoder, exchange both ways, sphere head (widths 0.08 / 0.25)":
    {config: synthetic_fusion.yaml, set: [model.head=sphere, model.width=0.25, model.grid_width=0.08], role: ours}
  "Equirect UNet, zero padding (width 1/6)":
    {config: synthetic_equirect.yaml, role: baseline}
  "Packed 2-D control, 2x2 pixel_unshuffle, circular (width 0.32)":
    {config: synthetic_equirect.yaml, set: [model.pack=2, model.width=0.32, model.padding=circular], role: baseline}
# The report's claim beyond the main table: in each of these groups every sphere and fusion row
# against the group's best 2-D row; and the default against the main table's best 2-D baseline.
claim:
  groups:
    - "Frontier at 128x256, about 0.33 GFLOP"
    - "Frontier at 128x256, about 1.25 GFLOP"
    - "At 256x512 ({5,2}, the paper's 3D60 setting), about 1.25 GFLOP"
    - "The default (trained with rotations up to 20 degrees) against the 2-D models trained the same way"
  default:
    group: "The default (trained with rotations up to 20 degrees) against the 2-D models trained the same way"
    row: "SphereDepth, rotation-augmented (the default)"
  next:
    - "Real panoramas. The paper's claim was made on 3D60, Stanford2D3D and Matterport3D; none can be downloaded here. `scripts/prepare.py` and configs/3d60.yaml, stanford2d3d.yaml and matterport3d.yaml are ready for them."
    - "Longer training. Every run here is 10 or 12 epochs on 300 or 400 panoramas, so a model that converges faster is favoured."
    - "A wider stencil on the sphere. The mesh kernel reads 4 faces where a 3x3 kernel reads 9 pixels. A two-ring stencil (the 12 faces around a face, or its 3 vertices' fans) would give a mesh layer the grid's receptive field, made narrower to keep the FLOPs."
    - "The sphere-head fusion (grid -> sphere only) at 256x512. Only the grid-head fusion was run there."
    - "More seeds at 256x512. The 4x4-packed UNet's spread over 3 seeds (±0.019 MRE) is what leaves that comparison a tie."
ablations:
  # The frontier at the resolutions users run (data.height 128 and 256; 300 training panoramas,
  # 10 epochs): every family at two budgets, widths matched within 10% of the budget's FLOPs
  # (the report prints each row's). The first row of each group, the 2x2-packed equirect UNet,
  # is what the others are paired against.
  "Frontier at 128x256, about 0.33 GFLOP":
    seeds: [0, 1, 2]
    set: [data.height=128, data.width=256, "data.synthetic_sizes=[300,40,40]", train.epochs=10]
    rows:
      "Equirect circular, 2x2 packed (width 0.16)":
        {config: synthetic_equirect.yaml, set: [model.padding=circular, model.pack=2, model.width=0.16]}
      "Equirect circular, full resolution (width 0.08)":
        {config: synthetic_equirect.yaml, set: [model.padding=circular, model.width=0.08]}
      "Equirect circular, 4x4 packed (width 0.31)":
        {config: synthetic_equirect.yaml, set: [model.padding=circular, model.pack=4, model.width=0.31]}
      "SphereDepth {4,2} (width 0.29)": {config: synthetic.yaml, set: [model.mr=4, model.tr=2, model.width=0.29]}
      "SphereDepth {5,1} (width 0.15)": {config: synthetic.yaml, set: [model.mr=5, model.tr=1, model.width=0.15]}
      "Fusion {4,2} + grid 2x2 packed (widths 0.114 / 0.19)":
        {config: synthetic_fusion.yaml, set: [model.mr=4, model.tr=2, model.pack=2, model.width=0.19, model.grid_width=0.114]}
  "Trained with random 3-D rotations up to 20 degrees (data.rotation_degrees=20)":
    seeds: [0, 1, 2]
    rows:
      "SphereDepth, level training": {config: synthetic.yaml}
      "SphereDepth, rotation-augmented": {config: synthetic.yaml, set: [data.rotation_degrees=20]}
      "Equirect circular, rotation-augmented": {config: synthetic_equirect.yaml, set: [model.padding=circular, data.rotation_degrees=20]}
      "Fusion, rotation-augmented": {config: synthetic_fusion.yaml, set: [data.rotation_degrees=20]}
  "Slot frames under tilt (MR 4, TR 1, width 0.3)":
    seeds: [0, 1, 2]
    rows:
      "oriented, north (the default's frames)": {config: synthetic.yaml}
      "oriented, canonical": {config: synthetic.yaml, set: [model.labelling=canonical]}
  "Training precision: bf16 autocast against fp32 (MR 4, TR 1, width 0.3)":
    seeds: [0, 1, 2]
    rows:
      "fp32 (the default's precision)": {config: synthetic.yaml}
      "bf16 (train.precision=bf16, fp32 weights)": {config: synthetic.yaml, set: [train.precision=bf16]}
  "Fusion: each branch alone, which way the features cross, which branch predicts, at which stages":
    seeds: [0, 1, 2]
    rows:
      "exchange both ways, grid head (the fusion row)": {config: synthetic_fusion.yaml}
      "sphere -> grid only, grid head": {config: synthetic_fusion.yaml, set: [model.exchange=to_grid]}
      "exchange both ways, sphere head (widths 0.08 / 0.25)":
        {config: synthetic_fusion.yaml, set: [model.head=sphere, model.width=0.25, model.grid_width=0.08]}
      "grid -> sphere only, sphere head (widths 0.08 / 0.25)":
        {config: synthetic_fusion.yaml, set: [model.head=sphere, model.exchange=to_sphere, model.width=0.25, model.grid_width=0.08]}
      "the grid branch alone (equirect UNet, circular, width 0.12)":
        {config: synthetic_equirect.yaml, set: [model.padding=circular, model.width=0.12]}
      "the mesh branch alone (SphereDepth, width 0.2)": {config: synthetic.yaml, set: [model.width=0.2]}
      "exchange after the finest stage only (stage 0), grid head":
        {config: synthetic_fusion.yaml, set: ["model.exchange_stages=[0]"]}
      "exchange after the coarsest stage only (stage 3), grid head":
        {config: synthetic_fusion.yaml, set: ["model.exchange_stages=[3]"]}
  "Frontier at 128x256, about 1.25 GFLOP":
    seeds: [0, 1, 2]
    set: [data.height=128, data.width=256, "data.synthetic_sizes=[300,40,40]", train.epochs=10]
    rows:
      "Equirect circular, 2x2 packed (width 0.31)":
        {config: synthetic_equirect.yaml, set: [model.padding=circular, model.pack=2, model.width=0.31]}
      "Equirect circular, full resolution (width 0.16)":
        {config: synthetic_equirect.yaml, set: [model.padding=circular, model.width=0.16]}
      "Equirect circular, 4x4 packed (width 0.62)":
        {config: synthetic_equirect.yaml, set: [model.padding=circular, model.pack=4, model.width=0.62]}
      "SphereDepth {4,2} (width 0.59)": {config: synthetic.yaml, set: [model.mr=4, model.tr=2, model.width=0.59]}
      "SphereDepth {5,1} (width 0.3)": {config: synthetic.yaml, set: [model.mr=5, model.tr=1, model.width=0.3]}
      "Fusion {4,2} + grid 2x2 packed (widths 0.24 / 0.4)":
        {config: synthetic_fusion.yaml, set: [model.mr=4, model.tr=2, model.pack=2, model.width=0.4, model.grid_width=0.24]}
      # the fusion that helped at 64x128 (grid -> sphere only, the sphere's decoder predicts), its
      # widths in the same proportion to the grid-head row's as there
      "Fusion {4,2} + grid 2x2 packed, grid -> sphere only, sphere head (widths 0.16 / 0.5)":
        {config: synthetic_fusion.yaml, set: [model.mr=4, model.tr=2, model.pack=2, model.head=sphere, model.exchange=to_sphere, model.width=0.5, model.grid_width=0.16]}
  "At 256x512 ({5,2}, the paper's 3D60 setting), about 1.25 GFLOP":
    seeds: [0, 1, 2]
    set: [data.height=256, data.width=512, "data.synthetic_sizes=[300,40,40]", train.epochs=10]
    rows:
      "Equirect circular, 4x4 packed (width 0.3)":
        {config: synthetic_equirect.yaml, set: [model.padding=circular, model.pack=4, model.width=0.3]}
      "SphereDepth {5,2} (width 0.28)": {config: synthetic.yaml, set: [model.mr=5, model.tr=2, model.width=0.28]}
      "Fusion {5,2} + grid 4x4 packed (widths 0.15 / 0.25)":
        {config: synthetic_fusion.yaml, set: [model.mr=5, model.tr=2, model.pack=4, model.width=0.25, model.grid_width=0.15]}
  "The default (trained with rotations up to 20 degrees) against the 2-D models trained the same way":
    seeds: [0, 1, 2]
    rows:
      "SphereDepth, rotation-augmented (the default)": {config: synthetic.yaml, set: [data.rotation_degrees=20]}
      "Equirect circular, rotation-augmented": {config: synthetic_equirect.yaml, set: [model.padding=circular, data.rotation_degrees=20]}
      "Packed 2-D control (2x2, circular), rotation-augmented":
        {config: synthetic_equirect.yaml, set: [model.pack=2, model.width=0.32, model.padding=circular, data.rotation_degrees=20]}
      "Fusion, rotation-augmented": {config: synthetic_fusion.yaml, set: [data.rotation_degrees=20]}
  "Kernel x slot labelling (MR 3, TR 2, width 0.25)":
    seeds: [0, 1, 2]
    set: [model.mr=3, model.tr=2, model.width=0.25]
    rows:
      "paper: shared weights, canonical": {config: synthetic.yaml, set: [model.kernel=mesh, model.labelling=canonical]}
      "shared weights, native": {config: synthetic.yaml, set: [model.kernel=mesh, model.labelling=native]}
      "shared weights, north": {config: synthetic.yaml, set: [model.kernel=mesh, model.labelling=north]}
      "oriented, native": {config: synthetic.yaml, set: [model.kernel=oriented, model.labelling=native]}
      "oriented, canonical": {config: synthetic.yaml, set: [model.kernel=oriented, model.labelling=canonical]}
      "oriented, north (the default's kernel and frames)": {config: synthetic.yaml, set: [model.kernel=oriented, model.labelling=north]}
      "SubdivNet (rotation-invariant), north": {config: synthetic.yaml, set: [model.kernel=subdivnet, model.labelling=north]}
