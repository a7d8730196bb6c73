"""Argument checks shared by the geometry modules: each error names the argument and what was
expected."""

from __future__ import annotations

import numbers

import numpy as np

MAX_LEVEL = 9
"""Finest icosphere level the package builds (20 * 4**9 = 5,242,880 faces)."""


def check_level(
    level: object, name: str = "level", max_level: int = MAX_LEVEL, min_level: int = 0
) -> int:
    """Return ``level`` as an int, or raise if it is not an integer in ``min_level..max_level``."""
    if isinstance(level, bool) or not isinstance(level, numbers.Integral):
        raise TypeError(f"{name} must be an integer in {min_level}..{max_level}, got {level!r}")
    if not min_level <= int(level) <= max_level:
        raise ValueError(f"{name} must be an integer in {min_level}..{max_level}, got {level}")
    return int(level)


def level_of_faces(num_faces: int, name: str = "values") -> int:
    """The icosphere level with ``num_faces`` faces (``20 * 4**level``), or a clear error."""
    for level in range(MAX_LEVEL + 1):
        if num_faces == 20 * 4**level:
            return level
    raise ValueError(
        f"{name} must have 20 * 4**level rows (one per icosphere face, level 0..{MAX_LEVEL}), "
        f"got {num_faces}"
    )


def check_size(height: object, width: object) -> tuple[int, int]:
    """Validate an equirectangular grid size: positive integers with ``width == 2 * height``."""
    for name, value in (("height", height), ("width", width)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value <= 0:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if width != 2 * height:
        raise ValueError(
            f"an equirectangular panorama must have width == 2 * height, got height={height}, "
            f"width={width}"
        )
    return int(height), int(width)


SUPPORTED_IMAGE_DTYPES = (np.uint8, np.uint16, np.float32, np.float64)


def check_image(image: object, name: str = "image") -> np.ndarray:
    """Validate an equirectangular image ``[H, W]`` or ``[H, W, C]``: 2:1, supported dtype, finite
    values."""
    if not isinstance(image, np.ndarray):
        raise TypeError(
            f"{name} must be a numpy array [H, W] or [H, W, C], got {type(image).__name__}"
        )
    if (
        image.ndim not in (2, 3)
        or image.shape[0] == 0
        or image.shape[1] == 0
        or (image.ndim == 3 and image.shape[2] == 0)
    ):
        raise ValueError(f"{name} must have shape [H, W] or [H, W, C], got {list(image.shape)}")
    if image.dtype.type not in SUPPORTED_IMAGE_DTYPES:
        allowed = ", ".join(np.dtype(t).name for t in SUPPORTED_IMAGE_DTYPES)
        raise TypeError(f"{name} dtype must be one of {allowed}, got {image.dtype}")
    height, width = image.shape[:2]
    if width != 2 * height:
        raise ValueError(
            f"{name} must be an equirectangular panorama with width == 2 * height, "
            f"got {height}x{width} "
            "(resize it first, e.g. with cv2.resize)"
        )
    if image.dtype.kind == "f":
        bad = int(np.count_nonzero(~np.isfinite(image)))
        if bad:
            raise ValueError(
                f"{name} contains {bad} NaN or infinite values; mark invalid depth as 0 before "
                "sampling"
            )
    return image


def check_directions(directions: object, name: str = "directions") -> np.ndarray:
    """Validate unit-ish direction vectors ``[..., 3]`` (non-zero, finite) and return them as
    float64."""
    arr = np.asarray(directions, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape [..., 3], got {list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    if arr.size and np.any(np.einsum("...i,...i->...", arr, arr) == 0):
        raise ValueError(f"{name} must be non-zero vectors")
    return arr
