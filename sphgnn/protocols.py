"""The evaluation protocols of the 360° depth papers, as data: which pixels count, what is
clamped, whether the prediction is aligned by its median, and on which grid it is averaged.

The same model moves by 10-30% in relative error from one paper's evaluation code to another's;
``evaluate --protocol`` scores one checkpoint under several, side by side. Each protocol names the
peer's file it follows (docs/protocols.md has the table of what each does to one checkpoint).

Not a protocol: multiplying prediction and ground truth by the validity mask before the metrics
(PanoFormer's code does) counts every invalid pixel as a perfect match and inflates delta_n;
:func:`protocol_metrics` always drops invalid pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .metrics import MIN_DEPTH, depth_metrics


@dataclass(frozen=True)
class Protocol:
    """One paper's evaluation rule.

    Attributes:
        name: what ``--protocol`` calls it.
        source: one line: the peer's code it follows.
        valid_above: ground truth must be above this (metres) to count.
        cap: ground truth must be at most this to count (``None``: the run's ``data.max_depth``,
            16 m on Matterport3D and Stanford2D3D, 10 m on 3D60), unless ``keep_beyond_cap``.
        keep_beyond_cap: ground truth beyond the cap counts too, as the cap (HoHoNet).
        clip_gt: the counted ground truth is clamped to ``[floor, cap]``.
        floor: the prediction (and with ``clip_gt`` the ground truth) is clamped to
            ``[floor, cap]``.
        median: scale each prediction by ``median(gt) / median(pred)`` over its counted pixels
            first (scale-free models).
        sphere: average over the sphere, each sample weighted by its solid angle, instead of over
            the equirectangular pixels.
    """

    name: str
    source: str
    valid_above: float = MIN_DEPTH
    cap: float | None = None
    keep_beyond_cap: bool = False
    clip_gt: bool = False
    floor: float = MIN_DEPTH
    median: bool = False
    sphere: bool = False

    def cap_for(self, max_depth: float) -> float:
        """The cap of a run whose ``data.max_depth`` is ``max_depth``."""
        return max_depth if self.cap is None else self.cap


PROTOCOLS: dict[str, Protocol] = {
    p.name: p
    for p in (
        Protocol(
            "spheredepth",
            "SphereDepth (Yan et al. 2022) and its Table 5 peers: 0.1 < gt <= max depth (16 m, "
            "10 m on 3D60), prediction clamped to [0.1, max depth]; sphgnn's default",
        ),
        Protocol(
            "unifuse",
            "UniFuse `UniFuse/metrics.py` `compute_depth_metrics` with its datasets' "
            "0 < gt <= 10 m mask: ground truth and prediction clamped to [0.1, 10]. Its "
            "`gt[pred > 10] = 10` "
            "(the ground truth clamped where the prediction exceeds 10 m, UniFuse issue #10) is "
            "not reproduced: the prediction is clamped instead",
            valid_above=0.0,
            cap=10.0,
            clip_gt=True,
        ),
        Protocol(
            "hohonet",
            "HoHoNet `test_depth.py` `eval_metric` (`--clip 10`): every gt > 0 counts; ground "
            "truth and prediction clamped to [0.01, 10]",
            valid_above=0.0,
            cap=10.0,
            keep_beyond_cap=True,
            clip_gt=True,
            floor=0.01,
        ),
        Protocol(
            "median",
            "median alignment for scale-free models (Depth Anywhere: gt <= 10 m): each prediction "
            "scaled by median(gt) / median(pred) over 0.1 < gt <= 10, then clamped to [0.1, 10]",
            cap=10.0,
            median=True,
        ),
        Protocol(
            "sphere",
            "area-uniform on the sphere (SphereUFormer; sphgnn's sphere grid): the spheredepth "
            "range, each sample weighted by its solid angle",
            sphere=True,
        ),
    )
}
"""Every protocol by name (``evaluate --protocol``)."""


def check_protocols(names: list[str] | tuple[str, ...]) -> list[str]:
    """``names`` checked against :data:`PROTOCOLS` (each once, in order)."""
    unknown = [n for n in names if n not in PROTOCOLS]
    if unknown or not names:
        raise ValueError(
            f"protocol must be one or more of {', '.join(PROTOCOLS)}, got "
            f"{', '.join(map(repr, unknown)) if unknown else 'none'}"
        )
    return list(dict.fromkeys(names))


def protocol_metrics(
    pred: np.ndarray,
    gt: np.ndarray,
    protocol: Protocol,
    max_depth: float,
    weights: np.ndarray | None = None,
) -> dict[str, float] | None:
    """The metrics of one image (pred and gt of one shape) under ``protocol``; ``weights``
    (broadcast to ``gt``) weigh each pixel or sample. ``None`` if no pixel counts."""
    return depth_metrics(
        pred,
        gt,
        protocol.cap_for(max_depth),
        protocol.valid_above,
        protocol.median,
        weights,
        floor=protocol.floor,
        keep_beyond_cap=protocol.keep_beyond_cap,
        clip_gt=protocol.clip_gt,
    )


__all__ = ["PROTOCOLS", "Protocol", "check_protocols", "protocol_metrics"]
