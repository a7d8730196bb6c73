"""Models built from :mod:`sphgnn.nn`, and the equirectangular baseline."""

from .equirect_unet import EquirectUNet
from .sphere_depth import SphereDepthUNet

__all__ = ["EquirectUNet", "SphereDepthUNet"]
