"""Depth of any equirectangular photo from a trained checkpoint, written as files a person can
use."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from .data.datasets import ASPECT_TOLERANCE
from .data.transforms import resize, resize_color
from .images import DEPTH_PNG_SCALE, write_depth_png, write_rgb_png
from .pointcloud import equirect_to_points, write_ply
from .training import build_domain, load_model, resolve_device
from .visualize import colorize_depth


class DepthPredictor:
    """A trained model (any of the project's: SphereDepth or the equirectangular baseline) that
    turns
    panoramas of any size into metric range depth.

    Args:
        checkpoint: a ``best.pt`` / ``last.pt`` written by training.
        device: ``"auto"``, ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
        interpolation: overrides the run's ``model.interpolation`` (how a sphere output becomes a
        map
            at the input's resolution: ``"smooth"`` or ``"nearest"``,
            :data:`~sphgnn.training.INTERPOLATIONS`).
    """

    def __init__(
        self, checkpoint: str | Path, device: str = "auto", interpolation: str | None = None
    ):
        self.device = resolve_device(device)
        self.model, self.config = load_model(checkpoint, self.device)
        self.domain = build_domain(self.config, self.model, interpolation)
        self.height, self.width = self.config.data.height, self.config.data.width

    @torch.no_grad()
    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """RGB uint8 [H, W, 3] (width / height near 2) -> depth float32 [H, W] in metres."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(
                f"expected an RGB uint8 image [H, W, 3], got {rgb.dtype} {list(rgb.shape)}"
            )
        h, w = rgb.shape[:2]
        if abs(w / h - 2.0) > ASPECT_TOLERANCE:
            raise ValueError(
                f"{h}x{w} is not an equirectangular panorama (width / height = {w / h:.3f}, "
                "expected 2)"
            )
        batch = self.domain.prepare(resize_color(rgb, self.height, self.width))
        finest = self.model(self.domain.inputs(batch, self.device))[0][0]
        depth = self.domain.equirect(
            finest, h, 2 * h
        )  # at the input's height (model.interpolation)
        return cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST) if w != 2 * h else depth

    def predict_file(self, path: str | Path, out_dir: str | Path) -> dict[str, Path]:
        """Write ``<stem>_depth.png`` (uint16 millimetres), ``<stem>_depth_color.png`` and
        ``<stem>.ply``."""
        path, out_dir = Path(path), Path(out_dir)
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"{path} is not a readable image")
        rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        try:
            depth = self.predict(rgb)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
        out = {
            "depth": out_dir / f"{path.stem}_depth.png",
            "preview": out_dir / f"{path.stem}_depth_color.png",
            "ply": out_dir / f"{path.stem}.ply",
        }
        write_depth_png(out["depth"], depth)
        write_rgb_png(out["preview"], colorize_depth(depth))
        h = rgb.shape[0]
        cloud_rgb, cloud_depth = resize(rgb, depth, h, 2 * h)
        points, colors = equirect_to_points(cloud_depth, cloud_rgb, z_up=True)
        write_ply(out["ply"], points, colors, z_up=True)
        return out


__all__ = ["DEPTH_PNG_SCALE", "DepthPredictor"]
