"""Features between the equirectangular grid and the icosphere: the exchange layers of a model
with a grid branch and a mesh branch (:class:`~sphgnn.models.FusionUNet`).

Both maps are fixed linear maps computed once from the exact geometry of
:mod:`sphgnn.sampling` (:func:`~sphgnn.sampling.grid_to_sphere_taps`,
:func:`~sphgnn.sampling.sphere_to_grid_taps`) and kept as tap tables, non-persistent buffers
that follow ``.to()`` and never enter a checkpoint: one gather and one weighted sum per call,
differentiable, traceable and exportable. Every output is a convex combination of inputs, so a
constant field stays constant.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from .. import mesh, sampling
from .._checks import check_level, check_size


class _Taps(torch.nn.Module):
    """``out[:, n] = sum_k weight[n, k] * x[:, index[n, k]]`` over the rows of ``[B, N_in, C]``."""

    def __init__(self, index, weight):
        super().__init__()
        self.register_buffer(
            "index", torch.tensor(np.asarray(index), dtype=torch.long), persistent=False
        )
        self.register_buffer(
            "weight", torch.tensor(np.asarray(weight), dtype=torch.float32), persistent=False
        )

    def taps(self, rows: Tensor) -> Tensor:
        """``[B, N_in, C] -> [B, *index.shape[:-1], C]``."""
        picked = rows[:, self.index.reshape(-1)].view(rows.size(0), *self.index.shape, -1)
        return (picked * self.weight.to(rows.dtype).unsqueeze(-1)).sum(-2)


class GridToSphere(_Taps):
    r"""Equirectangular features -> the faces of an icosphere level.

    With ``tr = 0`` each face takes the mean of bilinear samples at the centres of its
    descendants (:func:`~sphgnn.sampling.grid_to_sphere_taps`: ``depth`` levels down, by default
    the first level at least as fine as the grid, so a fine grid is averaged, not aliased). With
    ``tr > 0`` it samples the grid bilinearly at the level-``(level + tr)`` centres and packs the
    ``4**tr`` samples of each face in the frames of ``labelling``
    (:func:`~sphgnn.sampling.pack_subfaces`): on an RGB image, what
    :func:`~sphgnn.sampling.equirect_to_sphere` gives, as a layer.

    Args:
        level (int): the icosphere level of the output.
        height (int): grid rows (``width = 2 * height`` columns).
        tr (int, optional): packed samples per face, ``4**tr`` (default ``0``).
        labelling (str, optional): frames of the packed samples (default ``"north"``,
            :data:`sphgnn.mesh.DEFAULT_LABELLING`; pass the model's).
        depth (int, optional): averaging depth for ``tr = 0`` (default: matched to the grid).

    Shapes:
        - **input:** :math:`(B, C, H, W)`
        - **output:** :math:`(B, 20 \cdot 4^{level}, 4^{tr} C)`
    """

    def __init__(
        self,
        level: int,
        height: int,
        tr: int = 0,
        labelling: str = mesh.DEFAULT_LABELLING,
        depth: int | None = None,
    ):
        self.level, (self.height, self.width) = check_level(level), check_size(height, 2 * height)
        self.tr = check_level(tr, "tr", max_level=mesh.MAX_LEVEL - self.level)
        if self.tr:
            index, weight = sampling.bilinear_taps(
                mesh.face_centers(self.level + self.tr), self.height, self.width
            )
            index = sampling.pack_subfaces(index, self.tr, labelling).reshape(-1, 4**self.tr, 4)
            weight = sampling.pack_subfaces(weight, self.tr, labelling).reshape(index.shape)
        else:
            index, weight = sampling.grid_to_sphere_taps(self.level, self.height, self.width, depth)
        super().__init__(index, weight)

    def forward(self, x: Tensor) -> Tensor:
        """``[B, C, H, W] -> [B, F, 4**tr * C]``."""
        if x.dim() != 4 or tuple(x.shape[2:]) != (self.height, self.width):
            raise ValueError(
                f"x must have shape [B, C, {self.height}, {self.width}], got {list(x.shape)}"
            )
        out = self.taps(x.flatten(2).transpose(1, 2))
        return out.reshape(x.size(0), out.size(1), -1)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(level={self.level}, {self.height}x{self.width}, tr={self.tr})"
        )


class SphereToGrid(_Taps):
    r"""Face features of an icosphere level -> the equirectangular grid.

    Each pixel is the mean of the faces that contain a ``samples x samples`` lattice of points
    inside it (:func:`~sphgnn.sampling.sphere_to_grid_taps`; ``samples = 1`` is the face of the
    pixel centre, as :func:`~sphgnn.sampling.sphere_to_equirect`'s nearest mode; by default enough
    points to meet every face of a mesh finer than the grid).

    Args:
        level (int): the icosphere level of the input.
        height (int): grid rows (``width = 2 * height`` columns).
        samples (int, optional): lattice points per pixel side (default: matched to the mesh).

    Shapes:
        - **input:** :math:`(B, 20 \cdot 4^{level}, C)`
        - **output:** :math:`(B, C, H, W)`
    """

    def __init__(self, level: int, height: int, samples: int | None = None):
        self.level, (self.height, self.width) = check_level(level), check_size(height, 2 * height)
        super().__init__(
            *sampling.sphere_to_grid_taps(self.level, self.height, self.width, samples)
        )

    def forward(self, x: Tensor) -> Tensor:
        """``[B, F, C] -> [B, C, H, W]``."""
        if x.dim() != 3 or x.size(1) != mesh.num_faces(self.level):
            raise ValueError(
                f"x must have shape [B, {mesh.num_faces(self.level)}, C] (level {self.level}), "
                f"got {list(x.shape)}"
            )
        out = self.taps(x)  # [B, H W, C]
        return out.transpose(1, 2).reshape(x.size(0), -1, self.height, self.width)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(level={self.level}, {self.height}x{self.width})"


__all__ = ["GridToSphere", "SphereToGrid"]
