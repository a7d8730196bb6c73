"""Evaluation on the equirectangular grid at the ground truth's resolution (and area-weighted on the
sphere)."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .. import mesh, sampling
from .._checks import level_of_faces
from .._io import atomic_write_bytes
from ..images import write_rgb_png
from ..metrics import METRICS, MetricAverager, depth_metrics, latitude_band, seam_jumps
from ..pointcloud import equirect_to_points, write_ply
from ..visualize import depth_panel
from .build import build_dataset, build_to_sphere, resolve_device
from .checkpoint import load_model
from .domains import INTERPOLATIONS, build_domain, to_equirect


@torch.no_grad()
def evaluate(
    domain,
    batches: Iterable[dict],
    max_depth: float,
    device: torch.device | str = "cpu",
    median_scaling: bool = False,
    limit: int | None = None,
    on_image: Callable[[dict, np.ndarray], None] | None = None,
    predict: Callable[[Tensor], list[Tensor]] | None = None,
    min_depth: float = 0.1,
) -> dict:
    """Mean per-image metrics of ``domain.model`` (or ``predict``) over ``batches``.

    Returns ``{"equirect", "sphere" (area-weighted), "polar" (|latitude| > 60 deg, equirect grid):
    metrics, "seam": {"pred_jump", "gt_jump", "ratio"}, "images", "skipped"}``. ``on_image(sample,
    prediction [H, W])`` sees every evaluated image (for panels, point clouds). Valid pixels:
    ``min_depth < gt <= max_depth``.
    """
    predict = domain.model if predict is None else predict
    equirect, sphere, polar = MetricAverager(), MetricAverager(), MetricAverager()
    jumps: list[tuple[float, float]] = []
    area = band = None
    seen = 0
    for batch in batches:
        finest = predict(domain.inputs(batch, device))[0].float().cpu()
        for b in range(finest.shape[0]):
            if limit is not None and seen >= limit:
                break
            gt = batch["gt"][b].numpy()
            pred_eq = domain.equirect(finest[b], *gt.shape)
            equirect.add(
                depth_metrics(pred_eq, gt, max_depth, min_depth, median_scaling=median_scaling)
            )
            if band is None:
                band = latitude_band(*gt.shape)
            polar.add(
                depth_metrics(
                    pred_eq,
                    np.where(band, gt, 0.0),
                    max_depth,
                    min_depth,
                    median_scaling=median_scaling,
                )
            )
            jump = seam_jumps(pred_eq, gt)
            if jump is not None:
                jumps.append(jump)
            target, mask = batch["depth"][0][b].numpy(), batch["mask"][0][b].numpy()
            if area is None:  # solid angle of every sub-face, in the packed layout
                areas = mesh.face_areas(level_of_faces(target.size))[:, None]
                area = sampling.pack_subfaces(areas, domain.tr, domain.labelling)
            sphere.add(
                depth_metrics(
                    domain.sphere(finest[b]),
                    np.where(mask, target, 0.0),
                    max_depth,
                    min_depth,
                    median_scaling=median_scaling,
                    weights=area,
                )
            )
            if on_image is not None:
                on_image(
                    {
                        key: [v[b] for v in value] if key in ("depth", "mask") else value[b]
                        for key, value in batch.items()
                    },
                    pred_eq,
                )
            seen += 1
        if limit is not None and seen >= limit:
            break
    pred_jump, gt_jump = (np.mean([j[k] for j in jumps]) if jumps else float("nan") for k in (0, 1))
    return {
        "equirect": equirect.result(),
        "sphere": sphere.result(),
        "polar": polar.result(),
        "seam": {
            "pred_jump": float(pred_jump),
            "gt_jump": float(gt_jump),
            "ratio": float(pred_jump / gt_jump) if jumps and gt_jump > 0 else float("nan"),
        },
        "images": equirect.count,
        "skipped": equirect.skipped,
    }


def train_median_depth(dataset, limit: int = 200, min_depth: float = 0.1) -> float:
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
    out_dir: str | Path | None = None,
    panels: int = 0,
    point_clouds: int = 0,
    median_scaling: bool = False,
    baseline: bool = False,
    device: str = "auto",
    interpolation: str | None = None,
) -> dict:
    """Evaluate a checkpoint on a split of its own config (with ``overrides``) and write the
    results.

    Writes ``metrics.json`` and ``metrics.csv`` (one row per method and grid) in ``out_dir``
    (default ``<run>/eval_<split>``), and optionally RGB | GT | prediction panels and coloured PLY
    point clouds. ``baseline`` adds a constant prediction: the median training depth.
    ``interpolation`` overrides the config's ``model.interpolation`` (sphere models).
    """
    checkpoint = Path(checkpoint)
    dev = resolve_device(device)
    model, config = load_model(checkpoint, dev, overrides)
    to_sphere = build_to_sphere(config, model)
    domain = build_domain(config, model, interpolation)
    dataset = build_dataset(config, split, to_sphere, augment=False)
    if len(dataset) == 0:
        raise ValueError(f"the {split} split is empty")
    out = Path(out_dir) if out_dir is not None else checkpoint.parent / f"eval_{split}"
    out.mkdir(parents=True, exist_ok=True)
    max_depth, min_depth = config.data.max_depth, config.data.min_depth
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=config.train.batch_size, num_workers=config.data.num_workers
    )
    written = {"panels": [], "point_clouds": []}

    def save_pictures(sample: dict, pred: np.ndarray) -> None:
        name = sample["name"]
        if len(written["panels"]) < panels:
            panel = depth_panel(sample["rgb"].numpy(), sample["gt"].numpy(), [pred])
            path = out / f"{name}_panel.png"
            write_rgb_png(path, panel)
            written["panels"].append(str(path))
        if len(written["point_clouds"]) < point_clouds:
            points, colors = equirect_to_points(pred, sample["rgb"].numpy(), z_up=True)
            written["point_clouds"].append(
                str(write_ply(out / f"{name}.ply", points, colors, z_up=True))
            )

    results = {
        "checkpoint": str(checkpoint),
        "split": split,
        "min_depth": min_depth,
        "max_depth": max_depth,
        "median_scaling": median_scaling,
        "interpolation": getattr(domain, "interpolation", None),
        "methods": {},
    }
    name = "SphereDepth" if config.model.name == "spheredepth" else config.model.name
    results["methods"][name] = evaluate(
        domain, loader, max_depth, dev, median_scaling, on_image=save_pictures, min_depth=min_depth
    )
    if baseline:
        median = train_median_depth(
            build_dataset(config, "train", None, augment=False), min_depth=min_depth
        )
        results["methods"]["constant median"] = evaluate(
            domain,
            loader,
            max_depth,
            dev,
            median_scaling,
            predict=lambda x: domain.constant(x, median),
            min_depth=min_depth,
        )
        results["baseline_depth"] = median
    results.update(written)
    atomic_write_bytes(out / "metrics.json", json.dumps(results, indent=2).encode())
    rows = ["method,grid," + ",".join(METRICS)]
    for method, r in results["methods"].items():
        for grid in ("equirect", "sphere"):
            rows.append(
                f"{method},{grid},"
                + ",".join(f"{r[grid].get(k, float('nan')):.6f}" for k in METRICS)
            )
    atomic_write_bytes(out / "metrics.csv", ("\n".join(rows) + "\n").encode())
    results["out_dir"] = str(out)
    return results


def format_table(results: dict) -> str:
    """The paper's Table 5 columns as a markdown table, one row per method (equirect grid)."""
    head = "| method | " + " | ".join(METRICS) + " |"
    lines = [head, "|---|" + "---:|" * len(METRICS)]
    for method, r in results["methods"].items():
        lines.append(
            f"| {method} | "
            + " | ".join(f"{r['equirect'].get(k, float('nan')):.4f}" for k in METRICS)
            + " |"
        )
    return "\n".join(lines)


__all__ = [
    "INTERPOLATIONS",
    "evaluate",
    "evaluate_checkpoint",
    "format_table",
    "to_equirect",
    "train_median_depth",
]
