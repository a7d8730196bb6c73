"""Datasets and models from a run configuration (:mod:`sphgnn.training.config`)."""
from __future__ import annotations

from pathlib import Path

import torch

from ..data import Matterport3D, SphereSampler, Stanford2D3D, SyntheticPanoramas, ThreeD60
from ..data.datasets import PanoramaDataset
from ..data.transforms import training_transforms
from ..models import EquirectUNet, SphereDepthUNet
from .config import ConfigError

DATASETS = ("synthetic", "stanford2d3d", "matterport3d", "3d60")


def build_model(config: dict) -> torch.nn.Module:
    m = config["model"]
    if m["name"] == "equirect_unet":
        return EquirectUNet(width=m["width"], num_pools=m["num_pools"], padding=m["padding"], pack=m["pack"])
    if m["name"] != "spheredepth":
        raise ConfigError(f"model.name must be 'spheredepth' or 'equirect_unet', got {m['name']!r}")
    return SphereDepthUNet(m["mr"], m["tr"], width=m["width"], num_pools=m["num_pools"], kernel=m["kernel"],
                           labelling=m["labelling"], unpool=m["unpool"], checkpoint=m["checkpoint"])


def build_sampler(config: dict, model: torch.nn.Module) -> SphereSampler:
    m = config["model"]
    return SphereSampler(m["mr"], m["tr"], stages=model.output_stages, max_depth=config["data"]["max_depth"],
                         labelling=m["labelling"])


def build_dataset(config: dict, split: str, sampler: SphereSampler | None, augment: bool | None = None
                  ) -> PanoramaDataset:
    """``split`` is train, val or test; augmentation defaults to on for train only."""
    d = config["data"]
    augment = split == "train" if augment is None else augment
    transform = training_transforms(d["jitter"], d["rotation_degrees"]) if augment else None
    common = {"height": d["height"], "width": d["width"], "transform": transform, "sampler": sampler,
              "augment_seed": config["seed"]}
    name = d["dataset"]
    if name == "synthetic":
        return SyntheticPanoramas(split, seed=d["synthetic_seed"], sizes=tuple(d["synthetic_sizes"]),
                                  cache_dir=d["cache_dir"], **common)
    if name not in DATASETS:
        raise ConfigError(f"data.dataset must be one of {DATASETS}, got {name!r}")
    if d["root"] is None:
        raise ConfigError(f"data.root is required for {name}")
    split_file = d[f"{split}_split"]
    if name == "stanford2d3d":
        official = "test" if split in ("val", "test") else "train"
        return Stanford2D3D(Path(d["root"]), official, split_file=split_file, **common)
    if split_file is None:
        raise ConfigError(f"data.{split}_split (a split list file) is required for {name}")
    cls = Matterport3D if name == "matterport3d" else ThreeD60
    return cls(Path(d["root"]), split_file, **common)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"train.device is {name!r} but CUDA is not available")
    return device


__all__ = ["DATASETS", "build_dataset", "build_model", "build_sampler", "resolve_device"]
