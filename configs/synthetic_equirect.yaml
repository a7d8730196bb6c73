# The equirectangular baseline on the synthetic default: a plain 2-D UNet with SphereDepth's stages,
# on the same panoramas, loss, augmentation and budget. Width 2/3 of the sphere model's: a 3x3
# kernel has 9 taps where the mesh kernel has 4, so the parameter counts match.
base: synthetic.yaml
model:
  name: equirect_unet
  width: 0.1667
