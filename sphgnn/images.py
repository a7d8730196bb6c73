"""Image files: RGB and 16-bit millimetre depth PNGs written atomically, and photos read strictly.

:func:`read_rgb` refuses what would otherwise be silently wrong: a truncated JPEG or PNG (OpenCV
fills the missing rows with grey and carries on), an image too large to process within the
memory budget (read from the header, before decoding), and it ignores EXIF orientation, which
has no meaning for an equirectangular panorama (a camera's "rotate 180°" tag would turn it upside
down).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import cv2
import numpy as np

from ._io import atomic_write_bytes

DEPTH_PNG_SCALE = 1000.0
"""16-bit depth PNGs store millimetres: metres = value / 1000 (0 = no depth)."""

MAX_MEGAPIXELS = 100.0
"""Default limit of :func:`read_rgb`: 100 megapixels (e.g. 14142 x 7071) decode within about
2 GB together with the outputs written at the input's size."""


def encode_rgb_png(rgb: np.ndarray) -> bytes:
    """An RGB uint8 image [H, W, 3] as PNG bytes (OpenCV stores BGR; the flip happens here)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(
            f"expected an RGB uint8 image [H, W, 3], got {rgb.dtype} {list(rgb.shape)}"
        )
    return _encode(np.ascontiguousarray(rgb[..., ::-1]))


def encode_depth_png(depth: np.ndarray) -> bytes:
    """Metric depth [H, W] as uint16 PNG bytes of millimetres (clipped to 0 .. 65.535 m)."""
    if depth.ndim != 2:
        raise ValueError(f"expected a depth map [H, W], got shape {list(depth.shape)}")
    mm = np.clip(np.round(np.nan_to_num(depth, nan=0.0) * DEPTH_PNG_SCALE), 0, 65535)
    return _encode(mm.astype(np.uint16))


def write_rgb_png(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write an RGB uint8 image [H, W, 3] as a PNG, atomically."""
    return atomic_write_bytes(path, encode_rgb_png(rgb))


def write_depth_png(path: str | os.PathLike, depth: np.ndarray) -> Path:
    """Write metric depth [H, W] as a uint16 PNG of millimetres, atomically."""
    return atomic_write_bytes(path, encode_depth_png(depth))


def read_depth_png(path: str | os.PathLike) -> np.ndarray:
    """The metric depth float32 [H, W] of a millimetre PNG written by :func:`write_depth_png`."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.dtype != np.uint16 or image.ndim != 2:
        raise ValueError(f"{path} is not a 16-bit single-channel depth PNG")
    return image.astype(np.float32) / DEPTH_PNG_SCALE


def image_size(data: bytes) -> tuple[int, int] | None:
    """(height, width) from a PNG or JPEG header, without decoding; ``None`` for other formats."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
        width, height = struct.unpack(">II", data[16:24])
        return height, width
    if data[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(data):
            if data[i] != 0xFF:
                i += 1
                continue
            marker = data[i + 1]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7 or marker == 0xFF:
                i += 1 if marker == 0xFF else 2
                continue
            length = struct.unpack(">H", data[i + 2 : i + 4])[0]
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # a start of frame
                height, width = struct.unpack(">HH", data[i + 5 : i + 9])
                return height, width
            i += 2 + length
    return None


def _truncated(data: bytes) -> bool:
    """Whether a JPEG lacks its end-of-image marker or a PNG its IEND chunk (near the end: a few
    writers append bytes after them). The marker cannot occur inside JPEG entropy-coded data."""
    if data[:2] == b"\xff\xd8":
        return b"\xff\xd9" not in data[-1024:]
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return b"IEND" not in data[-64:]
    return False


def read_rgb(path: str | os.PathLike, max_megapixels: float = MAX_MEGAPIXELS) -> np.ndarray:
    """An RGB uint8 image [H, W, 3] from a file, as stored (EXIF orientation ignored).

    Raises ``FileNotFoundError`` if there is no such file and ``ValueError`` naming the file if it
    is a folder, unreadable, truncated, or larger than ``max_megapixels``.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder, not an image")
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found")
    data = path.read_bytes()
    size = image_size(data)
    if size is not None and size[0] * size[1] > max_megapixels * 1e6:
        raise ValueError(
            f"{path} is {size[0]}x{size[1]} ({size[0] * size[1] / 1e6:.0f} megapixels), above the "
            f"limit of {max_megapixels:g} megapixels (--max-megapixels)"
        )
    if _truncated(data):
        raise ValueError(f"{path} is truncated (the file ends before the image does)")
    flags = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if image is None:
        raise ValueError(f"{path} is not a readable image")
    if size is None and image.shape[0] * image.shape[1] > max_megapixels * 1e6:
        raise ValueError(
            f"{path} is {image.shape[0]}x{image.shape[1]}, above {max_megapixels:g} megapixels"
        )
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _encode(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("could not encode the image as PNG")
    return data.tobytes()


__all__ = [
    "DEPTH_PNG_SCALE",
    "MAX_MEGAPIXELS",
    "encode_depth_png",
    "encode_rgb_png",
    "image_size",
    "read_depth_png",
    "read_rgb",
    "write_depth_png",
    "write_rgb_png",
]
