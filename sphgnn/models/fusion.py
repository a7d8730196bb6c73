"""The sphere as a second branch: an equirectangular UNet and a SphereDepth encoder that exchange
features at every stage through the exact grid <-> sphere maps (:mod:`sphgnn.nn.exchange`)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from .. import mesh
from .._checks import check_level
from ..nn.exchange import GridToSphere, SphereToGrid
from .equirect_unet import EquirectUNet
from .sphere_depth import SphereDepthUNet

EXCHANGES = ("both", "to_sphere", "to_grid")
"""Which way features cross between the branches after each encoder stage. One way must end in
the predicting branch (``to_grid`` for the grid head, ``to_sphere`` for the sphere head): the
other way would leave a branch that no output depends on."""

HEADS = ("equirect", "sphere")
"""Where a :class:`FusionUNet` predicts: the grid branch's decoder or the mesh branch's."""

EXCHANGES_OF_HEAD = {"equirect": ("both", "to_grid"), "sphere": ("both", "to_sphere")}
"""The exchanges that reach each head: the others would leave a branch no output depends on."""


class FusionUNet(torch.nn.Module):
    r"""Two encoders in lock-step, one on the equirectangular grid and one on the icosphere, with
    features exchanged after every stage; the decoder of one of them predicts.

    Stage :math:`s` of the grid branch (:class:`EquirectUNet`'s blocks, circular padding by
    default) works at :math:`H / (p\,2^s)` rows, stage :math:`s` of the mesh branch
    (:class:`SphereDepthUNet`'s blocks) at level :math:`MR - s`. After both have run stage
    :math:`s`, with :math:`g` the grid features and :math:`m` the mesh features,

    .. math::
        m' = m + W_s\, \mathcal{S}_s(g), \qquad g' = g + V_s\, \mathcal{G}_s(m)

    where :math:`\mathcal{S}_s` (:class:`~sphgnn.nn.exchange.GridToSphere`) averages bilinear
    samples of the grid over each face, :math:`\mathcal{G}_s`
    (:class:`~sphgnn.nn.exchange.SphereToGrid`) gives each pixel the mean of the faces inside it,
    and :math:`W_s, V_s` are learned linear maps (additive fusion: concatenation followed by a
    linear layer whose own-branch block is the identity; PyTorch's default initialisation).
    ``exchange`` keeps one direction, the one into the predicting branch, and
    ``exchange_stages`` a subset of the stages. Both branches see the
    same image: the mesh branch's input is the image sampled at the centres of level
    :math:`MR + TR` and packed, as :class:`~sphgnn.data.ToSphere` does. The skips of the
    predicting branch carry the fused features into its decoder.

    Args:
        mr (int): mesh resolution of the mesh branch (its stage-0 level).
        tr (int): triangle resolution: ``4**tr`` samples per face of the mesh branch's input.
        height (int): image rows (``width = 2 * height``); a multiple of ``pack * 2**num_pools``.
        sphere_width (float, optional): channel multiplier of the mesh branch (default ``0.2``).
        grid_width (float, optional): channel multiplier of the grid branch (default ``0.12``).
        num_pools (int, optional): stages of both encoders minus one, at most ``mr``
            (default ``3``).
        kernel (str, optional): the mesh branch's convolution (default ``"oriented"``).
        labelling (str, optional): its slot labelling (default ``"north"``).
        padding (str, optional): the grid branch's padding (default ``"circular"``).
        pack (int, optional): the grid branch's ``pixel_unshuffle`` factor (default ``1``).
        exchange (str, optional): one of :data:`EXCHANGES` (default ``"both"``).
        exchange_stages (sequence of int, optional): the encoder stages after which features
            cross (``0 .. num_pools``; default ``None``: every stage).
        head (str, optional): one of :data:`HEADS` (default ``"equirect"``).
        depth_floor (float, optional): added to the heads' softplus (default ``1e-3``).

    Shapes:
        - **input:** ``x`` :math:`(B, 3, H, W)`, colours in ``[0, 1]``.
        - **output:** ``head="equirect"``: list of :math:`(B, 1, H / 2^s, W / 2^s)`;
          ``head="sphere"``: list of :math:`(B, 20 \cdot 4^{MR - s}, 4^{TR})`; finest first.
    """

    def __init__(
        self,
        mr: int,
        tr: int,
        height: int,
        sphere_width: float = 0.2,
        grid_width: float = 0.12,
        num_pools: int = 3,
        kernel: str = "oriented",
        labelling: str = mesh.DEFAULT_LABELLING,
        padding: str = "circular",
        pack: int = 1,
        exchange: str = "both",
        head: str = "equirect",
        depth_floor: float = 1e-3,
        exchange_stages: Sequence[int] | None = None,
    ):
        super().__init__()
        if exchange not in EXCHANGES:
            raise ValueError(f"exchange must be one of {EXCHANGES}, got {exchange!r}")
        if head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {head!r}")
        if exchange not in EXCHANGES_OF_HEAD[head]:
            raise ValueError(
                f"exchange={exchange!r} with head={head!r} sends nothing into the predicting "
                f"branch, so the other branch would be dead weight: use one of "
                f"{EXCHANGES_OF_HEAD[head]}"
            )
        self.mr, self.tr = check_level(mr, "mr"), check_level(tr, "tr")
        step = pack * 2**num_pools
        if isinstance(height, bool) or not isinstance(height, int) or height % step:
            raise ValueError(
                f"height must be a multiple of pack * 2**num_pools = {step}, got {height}"
            )
        self.height, self.width, self.num_pools = height, 2 * height, num_pools
        every = range(num_pools + 1)
        stages = tuple(every) if exchange_stages is None else tuple(sorted(set(exchange_stages)))
        if not stages or any(
            isinstance(s, bool) or not isinstance(s, int) or s not in every for s in stages
        ):
            raise ValueError(
                f"exchange_stages must be stages in 0..num_pools = {num_pools} (at least one), "
                f"got {exchange_stages!r}"
            )
        self.exchange, self.head, self.exchange_stages = exchange, head, stages
        self.labelling = labelling
        self.sphere = SphereDepthUNet(
            mr,
            tr,
            width=sphere_width,
            num_pools=num_pools,
            kernel=kernel,
            labelling=labelling,
            depth_floor=depth_floor,
            encoder_only=head != "sphere",
        )
        self.grid = EquirectUNet(
            width=grid_width,
            num_pools=num_pools,
            padding=padding,
            pack=pack,
            depth_floor=depth_floor,
            encoder_only=head != "equirect",
        )
        self.to_sphere = GridToSphere(mr, height, tr=tr, labelling=labelling)
        self.to_mesh = torch.nn.ModuleDict()  # grid -> mesh branch, per stage
        self.to_grid = torch.nn.ModuleDict()
        for stage in stages:
            rows, level = height // (pack * 2**stage), mr - stage
            cs, cg = self.sphere.stage_channels[stage], self.grid.stage_channels[stage]
            if exchange in ("both", "to_sphere"):
                self.to_mesh[str(stage)] = torch.nn.Sequential(
                    GridToSphere(level, rows), torch.nn.Linear(cg, cs)
                )
            if exchange in ("both", "to_grid"):
                self.to_grid[str(stage)] = torch.nn.ModuleDict(
                    {"map": SphereToGrid(level, rows), "proj": torch.nn.Conv2d(cs, cg, 1)}
                )

    @property
    def output_stages(self) -> list[int]:
        """Stages with a depth head, finest first (those of the predicting branch)."""
        return (self.grid if self.head == "equirect" else self.sphere).output_stages

    def forward(self, x: Tensor) -> list[Tensor]:
        """Depths of :attr:`output_stages`, finest first (shapes: see the class)."""
        if x.dim() != 4 or tuple(x.shape[1:]) != (3, self.height, self.width):
            raise ValueError(
                f"x must have shape [B, 3, {self.height}, {self.width}], got {list(x.shape)}"
            )
        batch, sphere, grid = x.size(0), self.sphere, self.grid
        m = sphere.layout(self.mr).pack(self.to_sphere(x))
        g = torch.nn.functional.pixel_unshuffle(x, grid.pack) if grid.pack > 1 else x
        mesh_skips, grid_skips = [], []
        for stage in range(self.num_pools + 1):
            m, g = sphere.encode_stage(m, stage, batch), grid.encode_stage(g, stage)
            layout, key = sphere.layout(self.mr - stage), str(stage)
            m_nodes = layout.unpack(m, batch) if key in self.to_grid else None
            if key in self.to_mesh:
                m = m + layout.pack(self.to_mesh[key](g))
            if key in self.to_grid:
                step = self.to_grid[key]
                g = g + step["proj"](step["map"](m_nodes))
            mesh_skips.append(m)
            grid_skips.append(g)
        if self.head == "equirect":
            return grid.decode(grid_skips)
        return sphere.decode(mesh_skips, batch)

    def extra_repr(self) -> str:
        """The resolutions, exchange and head in the repr."""
        return (
            f"mr={self.mr}, tr={self.tr}, image={self.height}x{self.width}, "
            f"faces={mesh.num_faces(self.mr)}, exchange={self.exchange!r}, head={self.head!r}"
            + (
                f", exchange_stages={list(self.exchange_stages)}"
                if len(self.exchange_stages) <= self.num_pools
                else ""
            )
        )


__all__ = ["EXCHANGES", "EXCHANGES_OF_HEAD", "HEADS", "FusionUNet"]
