"""Data: synthetic panoramas, the real datasets' loaders, transforms and the sphere-domain
sample."""

from .datasets import Matterport3D, PanoramaDataset, Stanford2D3D, ThreeD60, read_split_file
from .sample import ToSphere, masked_mean_pool
from .synthetic import SyntheticPanoramas, render_panorama

DATASETS = {
    "synthetic": SyntheticPanoramas,
    "stanford2d3d": Stanford2D3D,
    "matterport3d": Matterport3D,
    "3d60": ThreeD60,
}
"""``data.dataset`` -> the class that reads it."""

__all__ = [
    "DATASETS",
    "Matterport3D",
    "PanoramaDataset",
    "ToSphere",
    "Stanford2D3D",
    "SyntheticPanoramas",
    "ThreeD60",
    "masked_mean_pool",
    "read_split_file",
    "render_panorama",
]
