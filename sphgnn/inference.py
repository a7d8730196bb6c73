"""Depth of any equirectangular photo from a trained checkpoint, as files a person can use."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from ._io import atomic_write_files
from .data.transforms import camera_tilt, resize_color
from .images import (
    DEPTH_PNG_SCALE,
    MAX_MEGAPIXELS,
    check_panorama,
    encode_depth_png,
    encode_rgb_png,
    read_rgb,
)
from .pointcloud import equirect_to_points, ply_bytes
from .runtime import build_domain, resolve_device
from .runtime.onnx import load_for_inference
from .runtime.precision import check_precision, precision_context
from .sampling import pixel_directions, sample_directions
from .visualize import colorize_depth

MAP_HEIGHT = 1024
"""The prediction is interpolated to a map of at most this many rows (:meth:`DepthPredictor.
depth_map`), and each output is resized from it once (linear for ``smooth``, nearest for
``nearest``): memory stays bounded for any input size."""

PREVIEW_HEIGHT = 2048
"""Rows of the colour preview at most (inputs above are shrunk)."""

CLOUD_HEIGHT = 1024
"""Rows of the equirectangular grid behind the PLY point cloud at most (2M points)."""

OUTPUT_UNITS = (
    "depth PNGs: uint16 millimetres, 0 = no depth (each file says so: PNG text depth_unit=mm, "
    "depth_scale=0.001); point clouds: metres, up axis +z (in the PLY header)"
)
"""The units of :meth:`DepthPredictor.predict_file`'s outputs, as ``predict`` prints them once."""

OUTPUTS = ("depth", "preview", "ply")
"""The files of one input: ``<stem>_depth.png``, ``<stem>_depth_color.png``, ``<stem>.ply``."""


def output_paths(out_dir: str | Path, stem: str) -> dict[str, Path]:
    """Where :meth:`DepthPredictor.predict_file` writes the outputs of ``stem``."""
    out_dir = Path(out_dir)
    return {
        "depth": out_dir / f"{stem}_depth.png",
        "preview": out_dir / f"{stem}_depth_color.png",
        "ply": out_dir / f"{stem}.ply",
    }


class DepthPredictor:
    """A trained model (any of the project's: SphereDepth or the equirectangular baseline) that
    turns panoramas of any size into metric range depth.

    Args:
        checkpoint: a ``best.pt`` / ``last.pt`` written by training, or a ``.onnx`` file written
            by :func:`~sphgnn.runtime.onnx.export_onnx` (run by onnxruntime on the CPU).
        device: ``"auto"``, ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
        interpolation: overrides the run's ``model.interpolation`` (how a sphere output becomes a
            map at the input's resolution: ``"smooth"`` or ``"nearest"``,
            :data:`~sphgnn.runtime.INTERPOLATIONS`).
        precision: ``"fp32"`` or ``"bf16"`` (autocast; :mod:`sphgnn.runtime.precision`).
    """

    def __init__(
        self,
        checkpoint: str | Path,
        device: str = "auto",
        interpolation: str | None = None,
        precision: str = "fp32",
    ):
        self.precision = check_precision(precision)
        self.device = resolve_device(device)
        self.forward, self.config = load_for_inference(checkpoint, self.device, precision=precision)
        self.domain = build_domain(self.config, interpolation)
        self.height, self.width = self.config.data.height, self.config.data.width
        # how the map is resampled (resized, turned back): smoothly for smooth sphere outputs
        self.smooth = getattr(self.domain, "interpolation", "nearest") == "smooth"

    def predict(
        self, rgb: np.ndarray, name: str = "rgb", tilt: tuple[float, float] | None = None
    ) -> np.ndarray:
        """RGB uint8 [H, W, 3] (width / height near 2) -> depth float32 [H, W] in metres; ``name``
        names the image in the error for one that is not a panorama; ``tilt``: see
        :meth:`depth_map`."""
        return self._resized(self.depth_map(rgb, name, tilt), *rgb.shape[:2])

    @torch.no_grad()
    def depth_map(
        self, rgb: np.ndarray, name: str = "rgb", tilt: tuple[float, float] | None = None
    ) -> np.ndarray:
        """The prediction as an equirectangular map of ``min(H, MAP_HEIGHT)`` rows and twice as
        many columns (what :meth:`predict` resizes to the input).

        ``tilt``: the camera's ``(pitch, roll)`` in degrees
        (:func:`~sphgnn.data.transforms.camera_tilt`, the convention of ``evaluate --pitch
        --roll`` and of GPano's ``PosePitchDegrees`` / ``PoseRollDegrees``): the panorama is
        levelled first (a rotation on the sphere, at the map's size), and the map turned back into
        the input's own frame.
        """
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(
                f"expected an RGB uint8 image [H, W, 3], got {rgb.dtype} {list(rgb.shape)}"
            )
        check_panorama(*rgb.shape[:2], name)
        rows = min(rgb.shape[0], MAP_HEIGHT)
        rotation = camera_tilt(*tilt) if tilt is not None and any(tilt) else None
        if rotation is not None:  # the level view: direction d shows the input at R^T d
            small = resize_color(rgb, rows, 2 * rows)
            level = sample_directions(small, pixel_directions(rows, 2 * rows) @ rotation)
            rgb = np.clip(level + 0.5, 0, 255).astype(np.uint8)
        batch = self.domain.prepare(resize_color(rgb, self.height, self.width))
        with precision_context(self.device, self.precision):
            finest = self.forward(self.domain.inputs(batch, self.device))[0][0].float()
        depth = self.domain.equirect(finest, rows, 2 * rows)
        if rotation is None:
            return depth
        back = pixel_directions(rows, 2 * rows) @ rotation.T  # the input's d sees level R d
        return sample_directions(depth, back, "bilinear" if self.smooth else "nearest")

    def _resized(self, depth_map: np.ndarray, height: int, width: int) -> np.ndarray:
        """``depth_map`` at ``height x width`` (linear for ``smooth`` sphere outputs, else
        nearest)."""
        if depth_map.shape == (height, width):
            return depth_map
        flag = cv2.INTER_LINEAR if self.smooth else cv2.INTER_NEAREST
        return cv2.resize(depth_map, (width, height), interpolation=flag)

    def predict_file(
        self,
        path: str | Path,
        out_dir: str | Path,
        stem: str | None = None,
        overwrite: bool = False,
        max_megapixels: float = MAX_MEGAPIXELS,
        tilt: tuple[float, float] | None = None,
    ) -> dict[str, Path]:
        """Write ``<stem>_depth.png`` (uint16 millimetres, the input's size),
        ``<stem>_depth_color.png`` (a preview) and ``<stem>.ply`` (coloured point cloud, up axis
        +z): all three or none.

        ``stem`` defaults to the file's; ``tilt`` levels the panorama first (:meth:`depth_map`;
        :func:`~sphgnn.images.read_gpano_pose` reads a camera's own). Raises ``FileExistsError``
        when an output exists and not ``overwrite``; ``FileNotFoundError`` / ``ValueError``
        (naming the file) for inputs that are missing, unreadable, truncated, too large or not
        panoramas.
        """
        path = Path(path)
        out = output_paths(out_dir, path.stem if stem is None else stem)
        existing = [p.name for p in out.values() if p.exists()]
        if existing and not overwrite:
            raise FileExistsError(f"{', '.join(existing)} exist in {Path(out_dir)} (--overwrite)")
        rgb = read_rgb(path, max_megapixels)
        depth_map = self.depth_map(rgb, str(path), tilt)  # each output is made from it once
        h, w = rgb.shape[:2]
        depth = self._resized(depth_map, h, w)
        rows = min(h, PREVIEW_HEIGHT)
        preview = colorize_depth(self._resized(depth_map, rows, max(1, round(w * rows / h))))
        cloud_rows = min(h, CLOUD_HEIGHT)
        cloud_depth = self._resized(depth_map, cloud_rows, 2 * cloud_rows)
        cloud_rgb = resize_color(rgb, cloud_rows, 2 * cloud_rows)
        points, colors = equirect_to_points(cloud_depth, cloud_rgb, z_up=True)
        atomic_write_files(
            {
                out["depth"]: encode_depth_png(depth),
                out["preview"]: encode_rgb_png(preview),
                out["ply"]: ply_bytes(points, colors, z_up=True),
            }
        )
        return out


__all__ = [
    "CLOUD_HEIGHT",
    "DEPTH_PNG_SCALE",
    "MAP_HEIGHT",
    "OUTPUT_UNITS",
    "DepthPredictor",
    "output_paths",
]
