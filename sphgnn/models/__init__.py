"""Models built from :mod:`sphgnn.nn`: SphereDepth, the equirectangular baseline, and the fusion
of the two."""

from .equirect_unet import EquirectUNet
from .fusion import FusionUNet
from .sphere_depth import SphereDepthUNet

__all__ = ["EquirectUNet", "FusionUNet", "SphereDepthUNet"]
