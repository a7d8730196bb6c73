"""Image files the project writes: RGB PNGs and 16-bit millimetre depth PNGs, atomically."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from ._io import atomic_write_bytes

DEPTH_PNG_SCALE = 1000.0
"""16-bit depth PNGs store millimetres: metres = value / 1000 (0 = no depth)."""


def write_rgb_png(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write an RGB uint8 image [H, W, 3] as a PNG (OpenCV stores BGR; the flip happens here)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(
            f"expected an RGB uint8 image [H, W, 3], got {rgb.dtype} {list(rgb.shape)}"
        )
    return atomic_write_bytes(path, _encode(path, np.ascontiguousarray(rgb[..., ::-1])))


def write_depth_png(path: str | os.PathLike, depth: np.ndarray) -> Path:
    """Write metric depth [H, W] as a uint16 PNG of millimetres (clipped to 0 .. 65.535 m)."""
    if depth.ndim != 2:
        raise ValueError(f"expected a depth map [H, W], got shape {list(depth.shape)}")
    mm = np.clip(np.round(np.nan_to_num(depth, nan=0.0) * DEPTH_PNG_SCALE), 0, 65535).astype(
        np.uint16
    )
    return atomic_write_bytes(path, _encode(path, mm))


def read_depth_png(path: str | os.PathLike) -> np.ndarray:
    """The metric depth float32 [H, W] of a millimetre PNG written by :func:`write_depth_png`."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.dtype != np.uint16 or image.ndim != 2:
        raise ValueError(f"{path} is not a 16-bit single-channel depth PNG")
    return image.astype(np.float32) / DEPTH_PNG_SCALE


def _encode(path: str | os.PathLike, image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise ValueError(f"could not encode {path} as PNG")
    return data.tobytes()


__all__ = ["DEPTH_PNG_SCALE", "read_depth_png", "write_depth_png", "write_rgb_png"]
