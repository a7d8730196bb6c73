# The sphere as a second branch on the synthetic default: an equirectangular UNet (circular
# padding) and a SphereDepth encoder {MR 4, TR 1} (oriented kernel, north frames) exchanging
# features after every stage; the grid branch's decoder predicts. Widths 0.2 (mesh) and 0.12
# (grid): 0.308 GFLOP per forward, the sphere default's budget and 0.9x the equirect UNet's.
base: synthetic.yaml
model:
  name: fusion
  width: 0.2
  grid_width: 0.12
  padding: circular
  exchange: both
  head: equirect
