"""Where a model works: on the sphere (SphereDepth) or on the equirectangular image (the baseline).

A :class:`Domain` tells the one training and evaluation loop what a model eats, what it is
compared with, and how its output becomes an equirectangular depth map and a sphere signal, so
that both kinds of model see the same data, augmentation, loss and metrics. A domain is made from
the config alone (:func:`build_domain`): it holds no network, so an exported model needs none.
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from .. import mesh, sampling
from ..metrics import MIN_DEPTH
from ..models import head_stages
from .config import INTERPOLATIONS, Config


def to_equirect(
    depth: Tensor | np.ndarray,
    tr: int,
    height: int,
    width: int,
    labelling: str = mesh.DEFAULT_LABELLING,
    interpolation: str = "nearest",
) -> np.ndarray:
    """Stage-0 prediction [F_MR, 4^TR] packed in the frames of ``labelling`` -> equirectangular [H,
    W]."""
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
    depth = depth.detach().float().cpu().numpy() if isinstance(depth, Tensor) else np.asarray(depth)
    values = sampling.unpack_subfaces(depth, tr, labelling)[:, 0]
    return sampling.sphere_to_equirect(values, height, width, mode=interpolation)


def _image_inputs(batch: dict, device: torch.device) -> Tensor:
    return batch["rgb"].to(device, non_blocking=True).permute(0, 3, 1, 2).float() / 255.0


def _image_batch(rgb: np.ndarray) -> dict:
    return {"rgb": torch.from_numpy(np.ascontiguousarray(rgb))[None]}


class Domain(Protocol):
    """What the training and evaluation loop asks of a model's domain (``batch``: a collated
    batch of the dataset; ``finest``: the stage-0 output of one panorama). ``mr``, ``tr`` and
    ``labelling`` name the sphere its outputs are scored on."""

    mr: int
    tr: int
    labelling: str

    def inputs(self, batch: dict, device: torch.device) -> Tensor:
        """The model's input for ``batch``, on ``device``."""

    def has_valid_target(self, batch: dict) -> bool:
        """Whether ``batch`` (as loaded, on the host) has any valid target."""

    def targets(self, batch: dict, device: torch.device) -> tuple[list[Tensor], list[Tensor]]:
        """Targets and validity masks of every output stage, finest first."""

    def prepare(self, rgb: np.ndarray) -> dict:
        """A batch of one from an RGB uint8 panorama at the training size."""

    def constant(self, x: Tensor, value: float) -> list[Tensor]:
        """What a model predicting ``value`` everywhere would output for input ``x``."""

    def equirect(self, finest: Tensor, height: int, width: int) -> np.ndarray:
        """``finest`` as an equirectangular depth map ``[height, width]``."""

    def sphere(self, finest: Tensor) -> np.ndarray:
        """``finest`` in the layout of the sphere targets ``[F_MR, 4^TR]``."""


class SphereDomain:
    """Input ``x`` [B, 20*4^MR, 3*4^TR]; stage ``s`` predicts [B, 20*4^(MR-s), 4^TR].

    ``interpolation``: how the output becomes a map (:data:`INTERPOLATIONS`)."""

    def __init__(
        self,
        mr: int,
        tr: int,
        labelling: str = mesh.DEFAULT_LABELLING,
        interpolation: str = "smooth",
    ):
        self.mr, self.tr, self.labelling = mr, tr, labelling
        self.interpolation = interpolation

    def inputs(self, batch: dict, device: torch.device) -> Tensor:
        """The packed sphere colours of a batch, on ``device``."""
        return batch["x"].to(device, non_blocking=True)

    def has_valid_target(self, batch: dict) -> bool:
        """Whether any output stage of ``batch`` (as loaded, on the host) has a valid target."""
        return any(bool(m.any()) for m in batch["mask"])

    def targets(self, batch: dict, device: torch.device) -> tuple[list[Tensor], list[Tensor]]:
        """The sphere targets and validity masks of every output stage (made by the dataset's
        ToSphere)."""
        return (
            [t.to(device, non_blocking=True) for t in batch["depth"]],
            [m.to(device, non_blocking=True) for m in batch["mask"]],
        )

    def prepare(self, rgb: np.ndarray) -> dict:
        """A batch of one from an RGB uint8 panorama at the training size."""
        x = (
            sampling.equirect_to_sphere(
                rgb, self.mr, "bilinear", tr=self.tr, labelling=self.labelling
            )
            / 255.0
        )
        return {"x": torch.from_numpy(x).float()[None]}

    def constant(self, x: Tensor, value: float) -> list[Tensor]:
        """What a model predicting ``value`` everywhere would output (the trivial baseline)."""
        return [torch.full((x.shape[0], x.shape[1], 4**self.tr), float(value), device=x.device)]

    def equirect(self, finest: Tensor, height: int, width: int) -> np.ndarray:
        """Stage-0 output of one panorama -> depth [H, W] (``interpolation``: see
        :func:`to_equirect`)."""
        return to_equirect(finest, self.tr, height, width, self.labelling, self.interpolation)

    def sphere(self, finest: Tensor) -> np.ndarray:
        """Stage-0 output of one panorama in the layout of the sphere targets [F_MR, 4^TR]."""
        return finest.detach().float().cpu().numpy()


class ImageToSphereDomain(SphereDomain):
    """A model that reads the RGB image [B, 3, H, W] and predicts on the sphere (a fusion model
    with the mesh head): the inputs of :class:`EquirectDomain`, the outputs of
    :class:`SphereDomain`."""

    def inputs(self, batch: dict, device: torch.device) -> Tensor:
        """The RGB images of a batch as [B, 3, H, W] in [0, 1], on ``device``."""
        return _image_inputs(batch, device)

    def prepare(self, rgb: np.ndarray) -> dict:
        """A batch of one from an RGB uint8 panorama at the training size."""
        return _image_batch(rgb)

    def constant(self, x: Tensor, value: float) -> list[Tensor]:
        """What a model predicting ``value`` everywhere would output (the trivial baseline)."""
        faces = mesh.num_faces(self.mr)
        return [torch.full((x.shape[0], faces, 4**self.tr), float(value), device=x.device)]


class EquirectDomain:
    """Input the RGB image [B, 3, H, W]; stage ``s`` of ``stages`` predicts [B, 1, H / 2^s,
    W / 2^s] and is compared with the masked mean of the valid ground truth over each 2^s x 2^s
    block. ``mr``, ``tr``, ``labelling``: the sphere its output is also scored on."""

    def __init__(
        self,
        stages: list[int],
        mr: int,
        tr: int,
        labelling: str = mesh.DEFAULT_LABELLING,
        min_depth: float = MIN_DEPTH,
        max_depth: float = 16.0,
    ):
        self.stages, self.mr, self.tr, self.labelling = list(stages), mr, tr, labelling
        self.min_depth, self.max_depth = min_depth, max_depth

    def inputs(self, batch: dict, device: torch.device) -> Tensor:
        """The RGB images of a batch as [B, 3, H, W] in [0, 1], on ``device``."""
        return _image_inputs(batch, device)

    def has_valid_target(self, batch: dict) -> bool:
        """Whether ``batch`` (as loaded, on the host) has any valid ground truth."""
        gt = batch["gt"]
        return bool(((gt > self.min_depth) & (gt <= self.max_depth)).any())

    def targets(self, batch: dict, device: torch.device) -> tuple[list[Tensor], list[Tensor]]:
        """Block means of the valid ground truth (``min_depth < gt <= max_depth``) for every
        stage."""
        gt = batch["gt"].to(device, non_blocking=True)[:, None]
        valid = ((gt > self.min_depth) & (gt <= self.max_depth)).float()
        targets, masks = [], []
        for stage in self.stages:
            k = 2**stage
            total = F.avg_pool2d(gt * valid, k) if k > 1 else gt * valid
            count = F.avg_pool2d(valid, k) if k > 1 else valid
            targets.append(
                torch.where(count > 0, total / count.clamp_min(1e-12), torch.zeros_like(total))
            )
            masks.append(count > 0)
        return targets, masks

    def prepare(self, rgb: np.ndarray) -> dict:
        """A batch of one from an RGB uint8 panorama at the training size."""
        return _image_batch(rgb)

    def constant(self, x: Tensor, value: float) -> list[Tensor]:
        """What a model predicting ``value`` everywhere would output (the trivial baseline)."""
        return [torch.full((x.shape[0], 1, *x.shape[2:]), float(value), device=x.device)]

    def equirect(self, finest: Tensor, height: int, width: int) -> np.ndarray:
        """Stage-0 output of one panorama -> depth [H, W] (nearest resize if the sizes differ)."""
        depth = finest.detach().float().cpu().numpy()[0]
        if depth.shape != (height, width):
            depth = cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)
        return depth

    def sphere(self, finest: Tensor) -> np.ndarray:
        """The prediction at the face centres of SR (the pixel that contains each), packed like the
        targets."""
        depth = finest.detach().float().cpu().numpy()[0]
        values = sampling.equirect_to_sphere(
            np.ascontiguousarray(depth), self.mr + self.tr, "nearest"
        )
        return sampling.pack_subfaces(values[:, None], self.tr, self.labelling)


def build_domain(config: Config, interpolation: str | None = None) -> Domain:
    """The domain of ``config``'s model; ``interpolation`` overrides ``model.interpolation``."""
    m = config.model
    interpolation = interpolation or m.interpolation
    if m.name == "fusion" and m.head == "sphere":
        return ImageToSphereDomain(m.mr, m.tr, m.labelling, interpolation)
    if m.name != "spheredepth":
        stages = head_stages(m.num_pools)
        return EquirectDomain(
            stages, m.mr, m.tr, m.labelling, config.data.min_depth, config.data.max_depth
        )
    return SphereDomain(m.mr, m.tr, m.labelling, interpolation)


__all__ = [
    "INTERPOLATIONS",
    "Domain",
    "EquirectDomain",
    "ImageToSphereDomain",
    "SphereDomain",
    "build_domain",
    "to_equirect",
]
