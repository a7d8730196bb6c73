"""Evaluation on the equirectangular grid at the ground truth's resolution (and area-weighted on the
sphere)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .. import mesh, sampling
from .._checks import level_of_faces
from .._io import atomic_write_bytes, check_writable
from ..data.datasets import ListedPanoramas, warn_shared
from ..data.transforms import Tilt
from ..images import write_rgb_png
from ..metrics import METRICS, MIN_DEPTH, MetricAverager, depth_metrics, latitude_band, seam_jumps
from ..pointcloud import equirect_to_points, write_ply
from ..protocols import PROTOCOLS, check_protocols, protocol_metrics
from ..visualize import depth_panel
from .build import build_dataset, build_to_sphere, resolve_device
from .config import Config
from .domains import Domain, build_domain
from .onnx import load_for_inference
from .precision import check_precision, precision_context

CONSTANT = "constant median"
"""The method name of the constant baseline (the median training depth) in evaluation results."""


class _Scores:
    """The running means of one evaluation: the equirect grid, the sphere (area-weighted), the
    polar caps and the seam."""

    def __init__(
        self,
        domain: Domain,
        max_depth: float,
        min_depth: float,
        median_scaling: bool,
        protocols: tuple[str, ...] = (),
    ):
        self.domain = domain
        self.protocols = {name: (PROTOCOLS[name], MetricAverager()) for name in protocols}
        self.options = {"median_scaling": median_scaling}
        self.range = (max_depth, min_depth)
        self.equirect, self.sphere, self.polar = (
            MetricAverager(),
            MetricAverager(),
            MetricAverager(),
        )
        self.jumps: list[tuple[float, float]] = []
        self.area = self.band = None

    def add(self, finest: Tensor, gt: np.ndarray, target: np.ndarray, mask: np.ndarray):
        """Score one panorama's stage-0 output against its ground truth ``gt`` [H, W] and its
        sphere ``target`` / ``mask``; returns the prediction as a map [H, W]."""
        pred = self.domain.equirect(finest, *gt.shape)
        self.equirect.add(depth_metrics(pred, gt, *self.range, **self.options))
        if self.band is None:
            self.band = latitude_band(*gt.shape)
        self.polar.add(
            depth_metrics(pred, np.where(self.band, gt, 0.0), *self.range, **self.options)
        )
        jump = seam_jumps(pred, gt)
        if jump is not None:
            self.jumps.append(jump)
        if self.area is None:  # solid angle of every sub-face, in the packed layout
            areas = mesh.face_areas(level_of_faces(target.size))[:, None]
            self.area = sampling.pack_subfaces(areas, self.domain.tr, self.domain.labelling)
        on_sphere = self.domain.sphere(finest)
        target = np.where(mask, target, 0.0)
        self.sphere.add(
            depth_metrics(on_sphere, target, *self.range, **self.options, weights=self.area)
        )
        for protocol, averager in self.protocols.values():
            if protocol.sphere:
                metrics = protocol_metrics(on_sphere, target, protocol, self.range[0], self.area)
            else:
                metrics = protocol_metrics(pred, gt, protocol, self.range[0])
            averager.add(metrics)
        return pred

    def result(self) -> dict:
        """The means (see :func:`evaluate`)."""
        jumps = self.jumps
        pred_jump, gt_jump = (
            np.mean([j[k] for j in jumps]) if jumps else float("nan") for k in (0, 1)
        )
        return {
            "equirect": self.equirect.result(),
            "sphere": self.sphere.result(),
            "polar": self.polar.result(),
            "seam": {
                "pred_jump": float(pred_jump),
                "gt_jump": float(gt_jump),
                "ratio": float(pred_jump / gt_jump) if jumps and gt_jump > 0 else float("nan"),
            },
            "images": self.equirect.count,
            "skipped": self.equirect.skipped,
            **(
                {"protocols": {name: avg.result() for name, (_, avg) in self.protocols.items()}}
                if self.protocols
                else {}
            ),
        }


def _sample(batch: dict, b: int) -> dict:
    """Sample ``b`` of a collated batch (the per-stage lists ``depth`` and ``mask`` too)."""
    return {
        key: [v[b] for v in value] if key in ("depth", "mask") else value[b]
        for key, value in batch.items()
    }


@torch.no_grad()
def evaluate(
    predict: Callable[[Tensor], list[Tensor]],
    domain: Domain,
    batches: Iterable[dict],
    max_depth: float,
    device: torch.device | str = "cpu",
    *,
    median_scaling: bool = False,
    limit: int | None = None,
    on_image: Callable[[dict, np.ndarray], None] | None = None,
    min_depth: float = MIN_DEPTH,
    precision: str = "fp32",
    protocols: tuple[str, ...] = (),
) -> dict:
    """Mean per-image metrics of ``predict`` (a model, or any function with a model's outputs:
    stage tensors, finest first) over ``batches``.

    Returns ``{"equirect", "sphere" (area-weighted), "polar" (|latitude| > 60 deg, equirect grid):
    metrics, "seam": {"pred_jump", "gt_jump", "ratio"}, "images", "skipped"}``. ``on_image(sample,
    prediction [H, W])`` sees every evaluated image (for panels, point clouds). Valid pixels:
    ``min_depth < gt <= max_depth``. ``precision``: ``"fp32"`` or ``"bf16"`` (autocast).
    ``protocols`` (names of :data:`~sphgnn.protocols.PROTOCOLS`) adds ``"protocols": {name:
    metrics}``, each image scored under each.
    """
    scores = _Scores(domain, max_depth, min_depth, median_scaling, tuple(protocols))
    seen = 0
    for batch in batches:
        with precision_context(device, precision):
            finest = predict(domain.inputs(batch, device))[0].float().cpu()
        for b in range(finest.shape[0]):
            if limit is not None and seen >= limit:
                break
            pred = scores.add(
                finest[b],
                batch["gt"][b].numpy(),
                batch["depth"][0][b].numpy(),
                batch["mask"][0][b].numpy(),
            )
            if on_image is not None:
                on_image(_sample(batch, b), pred)
            seen += 1
        if limit is not None and seen >= limit:
            break
    return scores.result()


def train_median_depth(dataset, limit: int = 200, min_depth: float = MIN_DEPTH) -> float:
    """Median valid ground-truth depth over (up to ``limit``) training panoramas: the constant
    baseline."""
    values = []
    for i in range(min(len(dataset), limit)):
        gt = dataset[i]["gt"].numpy()
        values.append(gt[gt > min_depth])
    return float(np.median(np.concatenate(values)))


def evaluate_checkpoint(
    checkpoint: str | Path,
    split: str = "test",
    overrides: list[str] = (),
    *,
    out_dir: str | Path | None = None,
    panels: int = 0,
    point_clouds: int = 0,
    median_scaling: bool = False,
    baseline: bool = False,
    device: str = "auto",
    interpolation: str | None = None,
    precision: str = "fp32",
    tilt: float = 0.0,
    pitch: float = 0.0,
    roll: float = 0.0,
    protocols: tuple[str, ...] = (),
) -> dict:
    """Evaluate a checkpoint (or an exported ``.onnx`` model) on a split of its own config (with
    ``overrides``) and write the results.

    Writes ``metrics.json`` and ``metrics.csv`` (one row per method and grid) in ``out_dir``
    (default ``<run>/eval_<split>``), and optionally RGB | GT | prediction panels and coloured PLY
    point clouds. ``baseline`` adds a constant prediction: the median training depth.
    ``interpolation`` overrides the config's ``model.interpolation`` (sphere models);
    ``precision`` is ``"fp32"`` or ``"bf16"`` (:mod:`sphgnn.runtime.precision`).
    ``tilt``, ``pitch`` and ``roll`` (degrees) evaluate a tilted camera
    (:class:`~sphgnn.data.transforms.Tilt`): each panorama and its depth turned by the fixed pitch
    and roll, then by ``tilt`` about a random horizontal axis drawn from the config's seed and the
    image's index (rows of one seed see the same tilts). ``protocols``: evaluation rules of
    :data:`~sphgnn.protocols.PROTOCOLS` to score under as well, each a table of its own (the
    ``equirect`` / ``sphere`` results always follow the run's ``data.min_depth`` /
    ``max_depth``: the ``spheredepth`` protocol for the shipped configs).
    """
    checkpoint = Path(checkpoint)
    protocols = tuple(check_protocols(tuple(protocols))) if protocols else ()
    check_precision(precision)
    dev = resolve_device(device)
    forward, config = load_for_inference(checkpoint, dev, overrides, precision)
    domain = build_domain(config, interpolation)
    camera = Tilt(tilt, pitch, roll) if tilt or pitch or roll else None
    dataset = build_dataset(config, split, build_to_sphere(config), augment=False, transform=camera)
    if len(dataset) == 0:
        raise ValueError(f"the {split} split is empty")
    train = _listed_training_split(config, dataset, split)  # for the overlap check, the baseline
    out = Path(out_dir) if out_dir is not None else checkpoint.parent / f"eval_{split}"
    check_writable(out, folder=True, name="the evaluation folder (--out)")  # before the work
    out.mkdir(parents=True, exist_ok=True)
    d = config.data
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=config.train.batch_size, num_workers=d.num_workers
    )
    pictures = _Pictures(out, panels, point_clouds)
    results = {
        "checkpoint": str(checkpoint),
        "split": split,
        "min_depth": d.min_depth,
        "max_depth": d.max_depth,
        "median_scaling": median_scaling,
        "interpolation": getattr(domain, "interpolation", None),
        "precision": precision,
        "tilt": {"degrees": tilt, "pitch": pitch, "roll": roll},
        **(
            {"protocols": {name: PROTOCOLS[name].source for name in protocols}} if protocols else {}
        ),
        "methods": {},
    }
    common = {
        "protocols": protocols,
        "max_depth": d.max_depth,
        "device": dev,
        "median_scaling": median_scaling,
        "min_depth": d.min_depth,
        "precision": precision,
    }
    name = "SphereDepth" if config.model.name == "spheredepth" else config.model.name
    results["methods"][name] = evaluate(forward, domain, loader, on_image=pictures, **common)
    if baseline:
        if train is None:
            train = build_dataset(config, "train", None, augment=False)
        median = train_median_depth(train, min_depth=d.min_depth)
        constant = lambda x: domain.constant(x, median)  # noqa: E731
        results["methods"][CONSTANT] = evaluate(constant, domain, loader, **common)
        results["baseline_depth"] = median
    results.update(pictures.written)
    write_metrics(out, results)
    results["out_dir"] = str(out)
    return results


def _listed_training_split(config: Config, dataset, split: str):
    """The training split of a listed dataset evaluated on another ``split`` (warning when the
    two share panoramas), or ``None`` where there is none to list (a model only evaluated may
    come without its training list)."""
    if split == "train" or not isinstance(dataset, ListedPanoramas):
        return None
    try:
        train = build_dataset(config, "train", None, augment=False)
    except (OSError, ValueError):
        return None
    warn_shared(train, dataset, split)
    return train


class _Pictures:
    """``on_image`` of :func:`evaluate`: the first ``panels`` RGB | GT | prediction panels and the
    first ``point_clouds`` coloured PLY point clouds, written into ``out``."""

    def __init__(self, out: Path, panels: int, point_clouds: int):
        self.out, self.panels, self.point_clouds = out, panels, point_clouds
        self.written: dict[str, list[str]] = {"panels": [], "point_clouds": []}

    def __call__(self, sample: dict, pred: np.ndarray) -> None:
        name, rgb = sample["name"], sample["rgb"].numpy()
        if len(self.written["panels"]) < self.panels:
            path = write_rgb_png(
                self.out / f"{name}_panel.png", depth_panel(rgb, sample["gt"].numpy(), [pred])
            )
            self.written["panels"].append(str(path))
        if len(self.written["point_clouds"]) < self.point_clouds:
            points, colors = equirect_to_points(pred, rgb, z_up=True)
            path = write_ply(self.out / f"{name}.ply", points, colors, z_up=True)
            self.written["point_clouds"].append(str(path))


def strict_json(value):
    """``value`` with every non-finite float as ``None`` (JSON has no NaN or infinity)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value


def write_metrics(out: Path, results: dict) -> None:
    """``metrics.json`` (strict JSON: a metric no image could give is ``null``; ``images`` and
    ``skipped`` count them) and ``metrics.csv`` (one row per method and grid; empty cells)."""
    text = json.dumps(strict_json(results), indent=2, allow_nan=False)
    atomic_write_bytes(out / "metrics.json", text.encode())
    rows = ["method,grid," + ",".join(METRICS)]
    for method, r in results["methods"].items():
        tables = {grid: r[grid] for grid in ("equirect", "sphere")}
        tables.update({f"protocol={p}": m for p, m in r.get("protocols", {}).items()})
        for grid, metrics in tables.items():
            cells = (metrics.get(k, float("nan")) for k in METRICS)
            rows.append(
                f"{method},{grid},"
                + ",".join(f"{v:.6f}" if math.isfinite(v) else "" for v in cells)
            )
    atomic_write_bytes(out / "metrics.csv", ("\n".join(rows) + "\n").encode())


def format_table(results: dict) -> str:
    """The paper's Table 5 columns as markdown, one row per method: the equirect grid's table, or
    with ``protocols`` one table per protocol, each under its name."""
    protocols = list(results.get("protocols", {}))
    if not protocols:
        return _table({m: r["equirect"] for m, r in results["methods"].items()})
    parts = []
    for name in protocols:
        table = _table({m: r["protocols"][name] for m, r in results["methods"].items()})
        parts.append(f"Protocol {name}: {results['protocols'][name]}\n\n{table}")
    return "\n\n".join(parts)


def _table(rows: dict[str, dict[str, float]]) -> str:
    head = "| method | " + " | ".join(METRICS) + " |"
    lines = [head, "|---|" + "---:|" * len(METRICS)]
    for method, metrics in rows.items():
        cells = " | ".join(f"{metrics.get(k, float('nan')):.4f}" for k in METRICS)
        lines.append(f"| {method} | {cells} |")
    return "\n".join(lines)


__all__ = [
    "evaluate",
    "evaluate_checkpoint",
    "format_table",
    "train_median_depth",
]
