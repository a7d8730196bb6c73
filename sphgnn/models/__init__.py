"""Models built from :mod:`sphgnn.nn`."""
from .sphere_depth import SphereDepthUNet

__all__ = ["SphereDepthUNet"]
