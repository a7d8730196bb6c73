"""From an equirectangular (colour, depth) pair to what SphereDepth trains on.

The input is sampled at spherical resolution ``SR = MR + TR`` and packed into the paper's
``(MR, TR)`` layout; the depth target of output stage ``s`` lives at level ``MR - s + TR``, packed
the same way, pooled from SR one level at a time: each face holds the mean of its valid children
(a face with no valid child is invalid), so a child counts once whatever its own valid count.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from .. import mesh, sampling
from .._checks import MAX_LEVEL, check_level
from ..metrics import MIN_DEPTH


def masked_mean_pool(
    values: np.ndarray, valid: np.ndarray, times: int
) -> tuple[np.ndarray, np.ndarray]:
    """Pool [F] values ``times`` levels up: mean of the valid children, invalid when none is
    valid."""
    for _ in range(times):
        v = values.reshape(-1, 4)
        m = valid.reshape(-1, 4)
        count = m.sum(1)
        values = np.where(count > 0, (v * m).sum(1) / np.maximum(count, 1), 0.0).astype(
            values.dtype
        )
        valid = count > 0
    return values, valid


class ToSphere:
    """A dataset transform: one panorama (RGB, depth) -> its sample on the sphere (inputs and
    targets).

    Args:
        mr, tr: mesh and triangle resolution.
        stages: output stages to make targets for (e.g. ``SphereDepthUNet.output_stages``).
        min_depth, max_depth: depths in ``(min_depth, max_depth]`` are valid targets (the paper's
            "preset depth range"); ``max_depth=None`` keeps every positive depth above
            ``min_depth``.
        labelling: the model's slot labelling (default :data:`sphgnn.mesh.DEFAULT_LABELLING`):
            packed sub-faces follow its frames (:func:`sphgnn.sampling.pack_subfaces`); a ToSphere
            and a model with different labellings disagree on where each packed sample lies.

    Returns (``__call__``) a dict of tensors:
        ``x`` float32 [20*4^MR, 3*4^TR] (colour in 0..1), ``depth`` / ``mask`` lists with one
        float32 / bool [20*4^(MR-s), 4^TR] per stage, ``gt`` float32 [H, W] the equirectangular
        depth (0 = invalid) for evaluation at its own resolution, ``rgb`` uint8 [H, W, 3], ``name``.
    """

    def __init__(
        self,
        mr: int,
        tr: int,
        stages: Sequence[int] = (0, 1, 2, 3),
        min_depth: float = MIN_DEPTH,
        max_depth: float | None = None,
        labelling: str = mesh.DEFAULT_LABELLING,
    ):
        self.mr = check_level(mr, "mr")
        self.tr = check_level(tr, "tr", max_level=MAX_LEVEL - self.mr)
        self.stages = tuple(int(s) for s in stages)
        if any(not 0 <= s <= self.mr for s in self.stages):
            raise ValueError(f"stages must lie in 0..mr={self.mr}, got {self.stages}")
        self.min_depth, self.max_depth = min_depth, max_depth
        self.labelling = mesh.check_labelling(labelling)

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, name: str = "") -> dict:
        """Sample one panorama onto the sphere: the dict of tensors described above."""
        sr = self.mr + self.tr
        x = (
            sampling.equirect_to_sphere(
                rgb, self.mr, "bilinear", tr=self.tr, labelling=self.labelling
            )
            / 255.0
        )
        d = sampling.equirect_to_sphere(depth, sr, "nearest")
        valid = d > self.min_depth
        if self.max_depth is not None:
            valid &= d <= self.max_depth
        d = np.where(valid, d, 0.0).astype(np.float32)
        pooled, done = {}, 0  # each stage pooled on from the one before it: the same sums
        for s in sorted(set(self.stages)):
            d, valid = masked_mean_pool(d, valid, s - done)
            pooled[s], done = (d, valid), s
        depths, masks = [], []
        for s in self.stages:
            for values, out in zip(pooled[s], (depths, masks)):
                packed = sampling.pack_subfaces(values[:, None], self.tr, self.labelling)
                out.append(torch.from_numpy(packed.copy()))  # its own memory, whatever the stages
        return {
            "x": torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)),
            "depth": depths,
            "mask": masks,
            "gt": torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32)),
            "rgb": torch.from_numpy(np.ascontiguousarray(rgb)),
            "name": name,
        }

    def __repr__(self) -> str:
        return (
            f"ToSphere(mr={self.mr}, tr={self.tr}, stages={self.stages}, "
            f"min_depth={self.min_depth}, max_depth={self.max_depth}, labelling={self.labelling!r})"
        )


__all__ = ["ToSphere", "masked_mean_pool"]
