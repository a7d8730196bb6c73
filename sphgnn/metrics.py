"""Depth metrics, exactly as the evaluation protocol of the paper's Table 5 peers.

Per image, then the mean over images. Valid pixels: ``min_depth < gt <= max_depth`` (0.1 m and 10 m
for 3D60, 16 m for Stanford2D3D and Matterport3D); the prediction is clamped to
``[min_depth, max_depth]``. MAE = mean |gt - pred| (metres), MRE = mean |gt - pred| / gt, RMSE,
RMSE(log) with log10, and delta_n = share of pixels with max(gt / pred, pred / gt) < 1.25^n.
No median scaling unless asked. With ``weights`` (e.g. solid angles on the sphere) every mean is
weighted: area-weighted sphere metrics.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

METRICS = ("MRE", "MAE", "RMSE", "RMSE_log", "delta1", "delta2", "delta3")
"""The columns of the paper's Table 5, in its order."""
HIGHER_IS_BETTER = {"delta1", "delta2", "delta3"}

MIN_DEPTH = 0.1
"""The protocol's floor (metres): valid pixels have ``MIN_DEPTH < gt <= max_depth`` and
predictions are clamped to ``[MIN_DEPTH, max_depth]`` (``data.min_depth`` by default)."""


def depth_metrics(
    pred: np.ndarray,
    gt: np.ndarray,
    max_depth: float,
    min_depth: float = MIN_DEPTH,
    median_scaling: bool = False,
    weights: np.ndarray | None = None,
    *,
    floor: float | None = None,
    keep_beyond_cap: bool = False,
    clip_gt: bool = False,
) -> dict[str, float] | None:
    """Metrics of one image (any shape, pred and gt alike); ``None`` if it has no valid pixel.

    Valid pixels: ``min_depth < gt <= max_depth`` (beyond ``max_depth`` too with
    ``keep_beyond_cap``); the prediction is clamped to ``[floor, max_depth]`` (``floor``: default
    ``min_depth``), and with ``clip_gt`` the ground truth too: the knobs the peers' protocols turn
    (:mod:`sphgnn.protocols`)."""
    floor = min_depth if floor is None else floor
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape:
        raise ValueError(
            f"pred and gt must have one shape, got {list(pred.shape)} and {list(gt.shape)}"
        )
    valid = np.isfinite(gt) & (gt > min_depth)
    if not keep_beyond_cap:
        valid &= gt <= max_depth
    if not valid.any():
        return None
    p, g = pred[valid], gt[valid]
    if clip_gt:
        g = np.clip(g, floor, max_depth)
    w = None if weights is None else np.broadcast_to(np.asarray(weights, np.float64), gt.shape)
    w = None if w is None else w[valid]
    p = np.nan_to_num(p, nan=floor, posinf=max_depth, neginf=floor)
    if median_scaling:
        p = p * np.median(g) / max(np.median(p), 1e-12)
    return _metric_values(np.clip(p, floor, max_depth), g, w)


def _metric_values(pred: np.ndarray, gt: np.ndarray, weights: np.ndarray | None = None) -> dict:
    """The :data:`METRICS` of matched positive depths ``pred`` and ``gt`` (1-D, already selected
    and clamped), each mean weighted by ``weights`` (default equal)."""
    w = np.ones_like(gt) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()
    err = np.abs(gt - pred)
    ratio = np.maximum(gt / pred, pred / gt)
    out = {
        "MRE": float((w * err / gt).sum()),
        "MAE": float((w * err).sum()),
        "RMSE": float(np.sqrt((w * err**2).sum())),
        "RMSE_log": float(np.sqrt((w * (np.log10(gt) - np.log10(pred)) ** 2).sum())),
    }
    for n in (1, 2, 3):
        out[f"delta{n}"] = float((w * (ratio < 1.25**n)).sum())
    return out


def latitude_band(height: int, width: int, min_abs_latitude: float = 60.0) -> np.ndarray:
    """Pixels whose centre has ``|latitude| > min_abs_latitude`` degrees (the polar caps), bool
    [H, W]."""
    lat = (np.arange(height) + 0.5) / height * 180.0 - 90.0
    return np.repeat((np.abs(lat) > min_abs_latitude)[:, None], width, axis=1)


def seam_jumps(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float] | None:
    """Mean |depth(first column) - depth(last column)| of the prediction and of the ground truth,
    over the rows where both ground-truth pixels are valid: the discontinuity across 0/360
    degrees."""
    rows = (gt[:, 0] > 0) & (gt[:, -1] > 0)
    if not rows.any():
        return None
    return (
        float(np.abs(pred[rows, 0] - pred[rows, -1]).mean()),
        float(np.abs(gt[rows, 0] - gt[rows, -1]).mean()),
    )


class MetricAverager:
    """Mean of per-image metrics; images without a valid pixel are counted apart, not as zeros."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = defaultdict(float)
        self.count = 0
        self.skipped = 0

    def add(self, metrics: dict[str, float] | None) -> None:
        """Add one image's metrics; ``None`` (no valid pixel) counts as skipped."""
        if metrics is None:
            self.skipped += 1
            return
        for key, value in metrics.items():
            self.sums[key] += value
        self.count += 1

    def result(self) -> dict[str, float]:
        """The mean of each metric over the counted images, in :data:`METRICS` order (``{}`` if
        none)."""
        if not self.count:
            return {}
        return {key: self.sums[key] / self.count for key in METRICS if key in self.sums}


__all__ = [
    "HIGHER_IS_BETTER",
    "METRICS",
    "MIN_DEPTH",
    "MetricAverager",
    "depth_metrics",
    "latitude_band",
    "seam_jumps",
]
