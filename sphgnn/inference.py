"""Depth of any equirectangular photo from a trained checkpoint, written as files a person can use."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from ._io import atomic_write_bytes
from .data.datasets import ASPECT_TOLERANCE
from .data.transforms import resize, resize_color
from .pointcloud import equirect_to_points, write_ply
from .training.build import build_model, resolve_device
from .training.checkpoint import load_checkpoint
from .training.domains import build_domain
from .visualize import colorize_depth

DEPTH_PNG_SCALE = 1000.0
"""16-bit depth PNGs store millimetres: metres = value / 1000 (0 = no depth)."""


class DepthPredictor:
    """A trained model that turns panoramas of any size into metric range depth.

    ``interpolation`` overrides the run's ``model.interpolation`` (how a sphere output becomes a map
    at the input's resolution: ``"smooth"`` or ``"nearest"``, :data:`~sphgnn.training.evaluation.INTERPOLATIONS`).
    """

    def __init__(self, checkpoint: str | Path, device: str = "auto", interpolation: str | None = None):
        state = load_checkpoint(checkpoint)
        self.config = state["config"]
        self.device = resolve_device(device)
        self.model = build_model(self.config).to(self.device).eval()
        self.model.load_state_dict(state["model"])
        self.domain = build_domain(self.config, self.model, interpolation)
        self.height, self.width = self.config["data"]["height"], self.config["data"]["width"]

    @torch.no_grad()
    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """RGB uint8 [H, W, 3] (width / height near 2) -> depth float32 [H, W] in metres."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected an RGB uint8 image [H, W, 3], got {rgb.dtype} {list(rgb.shape)}")
        h, w = rgb.shape[:2]
        if abs(w / h - 2.0) > ASPECT_TOLERANCE:
            raise ValueError(f"{h}x{w} is not an equirectangular panorama (width / height = {w / h:.3f}, expected 2)")
        batch = self.domain.prepare(resize_color(rgb, self.height, self.width))
        finest = self.model(self.domain.inputs(batch, self.device))[0][0]
        depth = self.domain.equirect(finest, h, 2 * h)  # at the input's height (model.interpolation)
        return cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST) if w != 2 * h else depth

    def predict_file(self, path: str | Path, out_dir: str | Path) -> dict[str, Path]:
        """Write ``<stem>_depth.png`` (uint16 millimetres), ``<stem>_depth_color.png`` and ``<stem>.ply``."""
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
        mm = np.clip(np.round(depth * DEPTH_PNG_SCALE), 0, 65535).astype(np.uint16)
        atomic_write_bytes(out["depth"], cv2.imencode(".png", mm)[1].tobytes())
        preview = colorize_depth(depth)
        atomic_write_bytes(out["preview"], cv2.imencode(".png", preview[..., ::-1])[1].tobytes())
        h = rgb.shape[0]
        cloud_rgb, cloud_depth = resize(rgb, depth, h, 2 * h)
        points, colors = equirect_to_points(cloud_depth, cloud_rgb, z_up=True)
        write_ply(out["ply"], points, colors, z_up=True)
        return out


__all__ = ["DEPTH_PNG_SCALE", "DepthPredictor"]
