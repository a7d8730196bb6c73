"""Transforms of equirectangular (colour, depth) pairs; colour and depth always move together.

A transform is called as ``t(rgb, depth, rng) -> (rgb, depth)`` with ``rgb`` uint8 [H, W, 3], range
``depth`` float32 [H, W] (0 = invalid) and a ``numpy.random.Generator``. Depth is only ever moved
by whole pixels or taken from the nearest pixel: it is never interpolated across invalid pixels.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from .. import sampling

Pair = tuple[np.ndarray, np.ndarray]


class Compose:
    """Apply transforms in order."""

    def __init__(self, transforms: Sequence):
        self.transforms = list(transforms)

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, rng: np.random.Generator) -> Pair:
        """Apply each transform in turn to the pair."""
        for t in self.transforms:
            rgb, depth = t(rgb, depth, rng)
        return rgb, depth

    def __repr__(self) -> str:
        return f"Compose({self.transforms!r})"


def resize_color(rgb: np.ndarray, height: int, width: int) -> np.ndarray:
    """Colour with area (shrinking) or cubic (enlarging) interpolation."""
    if rgb.shape[:2] == (height, width):
        return rgb
    shrink = height * width < rgb.shape[0] * rgb.shape[1]
    return cv2.resize(
        rgb, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_CUBIC
    )


def resize(rgb: np.ndarray, depth: np.ndarray, height: int, width: int) -> Pair:
    """Colour as :func:`resize_color`, depth with nearest."""
    if depth.shape != (height, width):
        depth = cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)
    return resize_color(rgb, height, width), depth


class Resize:
    """Bring the pair to ``(height, width)``: :func:`resize` (colour area/cubic, depth nearest)."""

    def __init__(self, height: int, width: int):
        self.height, self.width = height, width

    def __call__(self, rgb, depth, rng=None) -> Pair:
        """The pair resized to ``(height, width)``; ``rng`` is unused."""
        return resize(rgb, depth, self.height, self.width)

    def __repr__(self) -> str:
        return f"Resize({self.height}, {self.width})"


class RandomYaw:
    """Rotate about the vertical axis by a whole number of pixel columns: exact on the sphere."""

    def __call__(self, rgb, depth, rng) -> Pair:
        """The pair rolled by the same random number of columns."""
        shift = int(rng.integers(rgb.shape[1]))
        return np.roll(rgb, shift, axis=1), np.roll(depth, shift, axis=1)

    def __repr__(self) -> str:
        return "RandomYaw()"


class RandomFlip:
    """Mirror left-right (longitude -> -longitude) with probability ``p``."""

    def __init__(self, p: float = 0.5):
        self.p = p

    def __call__(self, rgb, depth, rng) -> Pair:
        """The pair mirrored left-right with probability ``p``, else unchanged."""
        if rng.random() < self.p:
            return np.ascontiguousarray(rgb[:, ::-1]), np.ascontiguousarray(depth[:, ::-1])
        return rgb, depth

    def __repr__(self) -> str:
        return f"RandomFlip(p={self.p})"


class ColorJitter:
    """Random brightness, contrast and saturation factors in ``[1 - a, 1 + a]`` and a gamma in
    ``gamma``; colour only."""

    def __init__(
        self,
        brightness: float = 0.2,
        contrast: float = 0.2,
        saturation: float = 0.2,
        gamma: tuple[float, float] = (0.8, 1.25),
    ):
        self.brightness, self.contrast, self.saturation, self.gamma = (
            brightness,
            contrast,
            saturation,
            gamma,
        )

    def __call__(self, rgb, depth, rng) -> Pair:
        """The colour with random factors applied (uint8 again); depth unchanged."""
        x = rgb.astype(np.float32) / 255.0
        x = x * rng.uniform(1 - self.brightness, 1 + self.brightness)
        mean = x.mean()
        x = (x - mean) * rng.uniform(1 - self.contrast, 1 + self.contrast) + mean
        # the mean of the 3 channels as numpy sums them, (r + g) + b, a tenth of mean(axis=2)'s time
        gray = (x[..., 0:1] + x[..., 1:2] + x[..., 2:3]) / 3.0
        x = (x - gray) * rng.uniform(1 - self.saturation, 1 + self.saturation) + gray
        x = np.clip(x, 0.0, 1.0) ** rng.uniform(*self.gamma)
        return (x * 255.0 + 0.5).astype(np.uint8), depth

    def __repr__(self) -> str:
        return (
            f"ColorJitter(brightness={self.brightness}, contrast={self.contrast}, "
            f"saturation={self.saturation}, gamma={self.gamma})"
        )


def rotation_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation by ``angle`` (radians) about the unit ``axis``."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def rotate(rgb: np.ndarray, depth: np.ndarray, rotation: np.ndarray) -> Pair:
    """The panorama seen after turning the camera by ``rotation`` (3x3): output pixel direction
    ``d`` shows the input at ``rotation @ d``. Colour bilinear (seam and poles wrap), depth nearest
    (range is unchanged by a rotation about the camera centre)."""
    h, w = depth.shape
    src = (sampling.pixel_directions(h, w) @ np.asarray(rotation).T).reshape(-1, 3)
    u, v = sampling.direction_to_pixel(src, h, w)  # once for both where they share a size
    ru, rv = (u, v) if rgb.shape[:2] == (h, w) else sampling.direction_to_pixel(src, *rgb.shape[:2])
    out_rgb = sampling.sample_pixels(rgb, ru, rv, "bilinear").reshape(h, w, *rgb.shape[2:])
    out_depth = sampling.sample_pixels(depth, u, v, "nearest").reshape(h, w)
    return np.clip(out_rgb + 0.5, 0, 255).astype(np.uint8), out_depth.astype(np.float32)


class RandomRotation:
    """Rotate the whole sphere about a uniformly random axis by an angle up to ``max_degrees``
    (beyond the paper, which only yaws). 180 gives every rotation."""

    def __init__(self, max_degrees: float = 180.0):
        self.max_degrees = max_degrees

    def __call__(self, rgb, depth, rng) -> Pair:
        """The pair seen after a random rotation of the sphere (:func:`rotate`)."""
        axis = rng.normal(size=3)
        angle = np.radians(rng.uniform(-self.max_degrees, self.max_degrees))
        return rotate(rgb, depth, rotation_matrix(axis, angle))

    def __repr__(self) -> str:
        return f"RandomRotation(max_degrees={self.max_degrees})"


def camera_tilt(pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """The rotation of a camera pitched by ``pitch`` and rolled by ``roll`` (degrees), for
    :func:`rotate`: pitch turns about the horizontal axis ``+y`` (a quarter turn right of the
    centre column), roll about ``+x`` (the centre column's direction); the roll is applied
    first."""
    return rotation_matrix([0.0, 1.0, 0.0], np.radians(pitch)) @ rotation_matrix(
        [1.0, 0.0, 0.0], np.radians(roll)
    )


class Tilt:
    """A tilted camera, for evaluation: the fixed :func:`camera_tilt` of ``pitch`` and ``roll``,
    followed (when ``degrees`` is set) by a turn of exactly ``degrees`` about a horizontal axis of
    uniformly random azimuth drawn from ``rng`` (so a dataset's seed fixes every image's axis).

    Up moves by ``degrees`` (alone) on the sphere; colour bilinear, depth nearest
    (:func:`rotate`)."""

    def __init__(self, degrees: float = 0.0, pitch: float = 0.0, roll: float = 0.0):
        for name, value in (("degrees", degrees), ("pitch", pitch), ("roll", roll)):
            if not np.isfinite(value) or abs(value) > 180:
                raise ValueError(f"tilt {name} must be a finite angle in [-180, 180], got {value}")
        self.degrees, self.pitch, self.roll = float(degrees), float(pitch), float(roll)

    def rotation(self, rng: np.random.Generator | None) -> np.ndarray:
        """The rotation of one image (``rng`` draws the random axis; unused without
        ``degrees``)."""
        fixed = camera_tilt(self.pitch, self.roll)
        if not self.degrees:
            return fixed
        azimuth = rng.uniform(0.0, 2.0 * np.pi)
        axis = [np.cos(azimuth), np.sin(azimuth), 0.0]
        return rotation_matrix(axis, np.radians(self.degrees)) @ fixed

    def __call__(self, rgb, depth, rng) -> Pair:
        """The pair seen by the tilted camera."""
        return rotate(rgb, depth, self.rotation(rng))

    def __repr__(self) -> str:
        return f"Tilt(degrees={self.degrees}, pitch={self.pitch}, roll={self.roll})"


def training_transforms(jitter: bool = True, rotation_degrees: float = 0.0) -> Compose:
    """The paper's augmentation (random yaw, left-right flip, colour jitter) plus an optional
    rotation."""
    steps: list = [RandomYaw(), RandomFlip()]
    if jitter:
        steps.append(ColorJitter())
    if rotation_degrees:
        steps.append(RandomRotation(rotation_degrees))
    return Compose(steps)


__all__ = [
    "ColorJitter",
    "Compose",
    "RandomFlip",
    "RandomRotation",
    "RandomYaw",
    "Resize",
    "Tilt",
    "camera_tilt",
    "resize",
    "resize_color",
    "rotate",
    "rotation_matrix",
    "training_transforms",
]
