"""Masked depth losses: the paper's multi-scale log loss (Eq. 3) and the supplementary's L1 and
BerHu.

Every loss takes predictions and targets of any (equal) shape with a boolean ``mask`` of valid
targets; invalid entries never contribute and never produce NaN (their logs are never taken).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

LOSSES = ("log", "abs", "berhu")


def _valid(pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    if pred.shape != target.shape or mask.shape != target.shape:
        raise ValueError(
            f"pred, target and mask must have one shape, got {list(pred.shape)}, "
            f"{list(target.shape)}, {list(mask.shape)}"
        )
    return mask.bool() & (target > 0)


def depth_loss(
    pred: Tensor, target: Tensor, mask: Tensor, kind: str = "log", berhu_c: float = 0.2
) -> Tensor:
    """Mean over the valid entries of one stage.

    ``"log"``: ``|log gt - log pred|``; ``"abs"``: ``|gt - pred|``; ``"berhu"``: ``|e|`` below
    ``c``, ``(e^2 + c^2) / 2c`` above, with ``c = berhu_c * max |e|`` over the batch (BiFuse's
    choice).
    A stage without a valid entry contributes 0 (with a gradient of 0). Computed on every entry
    with the invalid ones weighted 0 (no boolean indexing), so that nothing waits for the device.
    """
    if kind not in LOSSES:
        raise ValueError(f"loss kind must be one of {LOSSES}, got {kind!r}")
    valid = _valid(pred, target, mask)
    weight = valid.to(pred.dtype)
    count = weight.sum().clamp_min(1.0)
    # invalid entries read 1 (their logs are 0, never -inf) and get no gradient
    p = torch.where(valid, pred, torch.ones_like(pred))
    t = torch.where(valid, target, torch.ones_like(target))
    if kind == "log":
        return ((torch.log(t) - torch.log(p.clamp_min(1e-6))).abs() * weight).sum() / count
    err = (t - p).abs() * weight
    if kind == "abs":
        return err.sum() / count
    c = (berhu_c * err.max()).detach().clamp_min(1e-6)
    return (torch.where(err < c, err, (err * err + c * c) / (2 * c)) * weight).sum() / count


def multi_scale_loss(
    preds: Sequence[Tensor],
    targets: Sequence[Tensor],
    masks: Sequence[Tensor],
    weights: Sequence[float] | None = None,
    kind: str = "log",
    berhu_c: float = 0.2,
) -> Tensor:
    """Eq. (3): ``sum_r l_r * mean_{valid p} loss(gt_r(p), pr_r(p))`` over the output stages."""
    if not len(preds) == len(targets) == len(masks):
        raise ValueError(
            f"got {len(preds)} predictions, {len(targets)} targets and {len(masks)} masks"
        )
    weights = [1.0] * len(preds) if weights is None else list(weights)
    if len(weights) != len(preds):
        raise ValueError(f"need one weight per stage ({len(preds)}), got {len(weights)}")
    return sum(
        w * depth_loss(p, t, m, kind, berhu_c) for w, p, t, m in zip(weights, preds, targets, masks)
    )


__all__ = ["LOSSES", "depth_loss", "multi_scale_loss"]
