"""Datasets and models from a run configuration (:mod:`sphgnn.runtime.config`)."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from ..data import DATASETS, Stanford2D3D, SyntheticPanoramas, ToSphere
from ..data.datasets import PanoramaDataset
from ..data.transforms import training_transforms
from ..models import MODELS, EquirectUNet, FusionUNet, SphereDepthUNet, head_stages
from .config import Config, ConfigError


def build_model(config: Config) -> torch.nn.Module:
    """The untrained network of ``config.model``."""
    m = config.model
    if m.name == "equirect_unet":
        return EquirectUNet(width=m.width, num_pools=m.num_pools, padding=m.padding, pack=m.pack)
    if m.name == "fusion":
        return FusionUNet(
            m.mr,
            m.tr,
            config.data.height,
            sphere_width=m.width,
            grid_width=m.grid_width,
            num_pools=m.num_pools,
            kernel=m.kernel,
            labelling=m.labelling,
            padding=m.padding,
            pack=m.pack,
            exchange=m.exchange,
            head=m.head,
            exchange_stages=m.exchange_stages,
        )
    if m.name != "spheredepth":
        raise ConfigError(f"model.name must be one of {tuple(MODELS)}, got {m.name!r}")
    return SphereDepthUNet(
        m.mr,
        m.tr,
        width=m.width,
        num_pools=m.num_pools,
        kernel=m.kernel,
        labelling=m.labelling,
        unpool=m.unpool,
        activation_checkpointing=m.activation_checkpointing,
    )


def build_to_sphere(config: Config) -> ToSphere:
    """The transform that puts a panorama and its depth on the sphere of ``config``'s model
    (inputs and targets of every output stage)."""
    m = config.model
    return ToSphere(
        m.mr,
        m.tr,
        stages=head_stages(m.num_pools),
        min_depth=config.data.min_depth,
        max_depth=config.data.max_depth,
        labelling=m.labelling,
    )


def build_dataset(
    config: Config,
    split: str,
    to_sphere: ToSphere | None,
    augment: bool | None = None,
    transform=None,
) -> PanoramaDataset:
    """``split`` is train, val or test; augmentation defaults to on for train only; an explicit
    ``transform`` (e.g. :class:`~sphgnn.data.transforms.Tilt`) replaces it."""
    d = config.data
    augment = split == "train" if augment is None else augment
    if transform is None and augment:
        transform = training_transforms(d.jitter, d.rotation_degrees)
    common = {
        "height": d.height,
        "width": d.width,
        "transform": transform,
        "to_sphere": to_sphere,
        "augment_seed": config.seed,
    }
    name = d.dataset
    if name == "synthetic":
        return SyntheticPanoramas(
            split,
            seed=d.synthetic_seed,
            sizes=tuple(d.synthetic_sizes),
            cache_dir=d.cache_dir,
            memory_mb=d.memory_cache_mb,
            **common,
        )
    if name not in DATASETS:
        raise ConfigError(f"data.dataset must be one of {tuple(DATASETS)}, got {name!r}")
    split_file = getattr(d, f"{split}_split")
    if name == "stanford2d3d":
        return Stanford2D3D(Path(d.root), split, split_file=split_file, **common)
    return DATASETS[name](Path(d.root), split_file, **common)  # Matterport3D, ThreeD60


def example_input(config: Config, batch: int = 1, seed: int = 0) -> torch.Tensor:
    """A random input batch of ``config``'s model: ``[B, 20 * 4^MR, 3 * 4^TR]`` packed sphere
    colours, or ``[B, 3, H, W]`` for the models that read the image (values in [0, 1))."""
    g = torch.Generator().manual_seed(seed)
    m = config.model
    if m.name != "spheredepth":
        return torch.rand(batch, 3, config.data.height, config.data.width, generator=g)
    return torch.rand(batch, 20 * 4**m.mr, 3 * 4**m.tr, generator=g)


TRAINING_BYTES_PER_PARAMETER = 16
"""fp32 weight, gradient and Adam's two moments: what training holds per parameter before any
activation."""


def free_memory(device: torch.device) -> int | None:
    """Bytes free on ``device`` now (the CPU's available physical memory); ``None`` if unknown."""
    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_trainable(config: Config, model: torch.nn.Module, device: torch.device) -> None:
    """Refuse a model whose weights, gradients and optimiser state alone exceed the free memory of
    ``device``, naming ``model.width``: such a run would swap or be killed without a word."""
    parameters = sum(p.numel() for p in model.parameters())
    need, free = TRAINING_BYTES_PER_PARAMETER * parameters, free_memory(device)
    if free is not None and need > free:
        raise ConfigError(
            f"model.width={config.model.width:g} gives {parameters / 1e6:,.0f} M parameters: "
            f"their weights, gradients and Adam state alone need {need / 2**30:.1f} GiB, and "
            f"{device} has {free / 2**30:.1f} GiB free; lower model.width"
        )


def resolve_device(name: str) -> torch.device:
    """``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"`` or ``"cuda:N"`` as a device."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise ConfigError(f"device must be auto, cpu, cuda or cuda:N, got {name!r}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"train.device is {name!r} but CUDA is not available")
    return device


__all__ = [
    "build_dataset",
    "build_model",
    "build_to_sphere",
    "check_trainable",
    "example_input",
    "resolve_device",
]
