"""Models built from :mod:`sphgnn.nn`: SphereDepth, the equirectangular baseline, and the fusion
of the two."""

from .equirect_unet import EquirectUNet
from .fusion import FusionUNet
from .sphere_depth import SphereDepthUNet, head_stages

MODELS = {"spheredepth": SphereDepthUNet, "equirect_unet": EquirectUNet, "fusion": FusionUNet}
"""``model.name`` -> the class it builds."""

__all__ = ["MODELS", "EquirectUNet", "FusionUNet", "SphereDepthUNet", "head_stages"]
