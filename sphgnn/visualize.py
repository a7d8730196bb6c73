"""Pictures of depth: colour-mapped depth with invalid pixels in red (as in the paper's figures),
panels."""

from __future__ import annotations

import cv2
import numpy as np

INVALID_COLOR = (255, 0, 0)


def display_range(depth: np.ndarray) -> float:
    """The 99th percentile of the valid depths: a colour scale that shows the room, not the
    outliers."""
    valid = np.asarray(depth)[np.isfinite(depth) & (np.asarray(depth) > 0)]
    return float(np.percentile(valid, 99)) if valid.size else 1.0


def colorize_depth(
    depth: np.ndarray, max_depth: float | None = None, invalid: np.ndarray | None = None
) -> np.ndarray:
    """Depth [H, W] -> RGB uint8 [H, W, 3]: near bright, far dark up to ``max_depth`` (default: the
    99th percentile of ``depth``); ``invalid`` pixels, and depth <= 0, in red."""
    depth = np.asarray(depth, dtype=np.float32)
    top = display_range(depth) if max_depth is None else max_depth
    scaled = np.clip(np.nan_to_num(depth) / max(top, 1e-6), 0.0, 1.0)
    rgb = cv2.applyColorMap((255 * (1.0 - scaled)).astype(np.uint8), cv2.COLORMAP_MAGMA)[
        ..., ::-1
    ].copy()
    bad = ~np.isfinite(depth) | (depth <= 0)
    if invalid is not None:
        bad |= invalid
    rgb[bad] = INVALID_COLOR
    return rgb


def depth_panel(
    rgb: np.ndarray, gt: np.ndarray, predictions: list[np.ndarray], max_depth: float | None = None
) -> np.ndarray:
    """RGB | GT | prediction(s), side by side, on one colour scale (default: the ground truth's
    99th percentile); invalid ground truth is red in every depth image."""
    invalid = ~(gt > 0)
    top = display_range(gt) if max_depth is None else max_depth
    images = [np.asarray(rgb, dtype=np.uint8), colorize_depth(gt, top)]
    images += [colorize_depth(p, top, invalid) for p in predictions]
    return np.concatenate(images, axis=1)


__all__ = ["colorize_depth", "depth_panel", "display_range"]
