"""docs/results.md: train and evaluate the runs of ``configs/results.yaml`` and report what holds.

Each run is trained by :class:`sphgnn.training.Trainer`, evaluated on the test split by
:func:`sphgnn.training.evaluation.evaluate_checkpoint` and profiled in a fresh process; its
``results.json`` makes the whole study resumable (a finished run is never trained again).
"""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import yaml

from ._io import atomic_write_bytes
from .metrics import HIGHER_IS_BETTER, METRICS
from .profiling import profile_in_subprocess
from .training import Trainer, load_config
from .training.evaluation import evaluate_checkpoint


def run_name(config: str, overrides: list[str], seed: int) -> str:
    digest = hashlib.sha1(json.dumps([config, sorted(overrides)]).encode()).hexdigest()[:8]
    return f"{Path(config).stem}_{digest}_seed{seed}"


def run(config_dir: Path, out_root: Path, config: str, overrides: list[str], seed: int) -> dict:
    """Train, evaluate (with the constant baseline) and profile one run, or read its saved results."""
    name = run_name(config, overrides, seed)
    done = out_root / name / "results.json"
    if done.is_file():
        return json.loads(done.read_text())
    cfg = load_config(config_dir / config, [*overrides, f"seed={seed}", f"data.synthetic_seed={seed}",
                                            f"output.dir={out_root}", f"output.name={name}"])
    start = time.perf_counter()
    trainer = Trainer(cfg)
    trainer.fit()
    train_seconds = time.perf_counter() - start
    evaluation = evaluate_checkpoint(out_root / name / "best.pt", "test", out_dir=out_root / name / "eval",
                                     baseline=True)
    result = {"name": name, "config": config, "overrides": overrides, "seed": seed, "train_seconds": train_seconds,
              "evaluation": evaluation, "history": trainer.history, "profile": profile_in_subprocess(cfg)}
    atomic_write_bytes(done, json.dumps(result, indent=1).encode())
    return result


def _method(result: dict) -> dict:
    """The trained model's evaluation (not the constant baseline's)."""
    return next(v for k, v in result["evaluation"]["methods"].items() if k != "constant median")


def _mean_std(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.4f}"
    return f"{np.mean(values):.4f} ± {np.std(values, ddof=1):.4f}"


def _metric_row(label: str, results: list[dict], grid: str, pick=_method) -> str:
    cells = [_mean_std([pick(r)[grid][k] for r in results]) for k in METRICS]
    return f"| {label} | {len(results)} | " + " | ".join(cells) + " |"


def _table_head(first: str = "method") -> list[str]:
    return [f"| {first} | runs | " + " | ".join(METRICS) + " |", "|---|---:|" + "---:|" * len(METRICS)]


def _unique(results: dict[str, list[dict]], ablations: dict[str, dict[str, dict]]) -> list[dict]:
    runs = [r for rs in results.values() for r in rs] + [r for g in ablations.values() for r in g.values()]
    return list({r["name"]: r for r in runs}.values())


def _better(a: float, b: float, metric: str) -> bool:
    return a > b if metric in HIGHER_IS_BETTER else a < b


def write_report(study: dict, results: dict[str, list[dict]], ablations: dict[str, dict[str, dict]],
                 out: Path, command: str, machine: str, figures: list[tuple[str, str]]) -> str:
    sphere, equirect = results["SphereDepth"], results["Equirect UNet"]
    seeds = [r["seed"] for r in sphere]
    resolved = load_config(Path(study["config_dir"]) / sphere[0]["config"], sphere[0]["overrides"])
    data, model = resolved["data"], resolved["model"]
    sizes = " / ".join(f"{n} {split}" for n, split in zip(data["synthetic_sizes"], ("train", "val", "test")))
    lines = [
        "# Results: does learning on the sphere pay off?",
        "",
        f"Produced by `{command}` on {time.strftime('%Y-%m-%d')} ({machine}). Synthetic indoor scenes "
        f"(`sphgnn.data.SyntheticPanoramas`, {sizes} panoramas at {data['height']}x{data['width']}, a new scene "
        f"set per seed), the budget `{' '.join(study['budget'])}` for every run, best validation checkpoint, test split. "
        f"Main comparison: {len(seeds)} runs (seeds {', '.join(map(str, seeds))}), mean ± standard deviation; "
        "ablations: one run (seed "
        f"{seeds[0]}). Metrics as the paper's Table 5 (equirectangular grid at the ground truth's resolution, "
        "0.1 < gt <= 16 m).",
        "",
        f"CPU budget: {sum(r['train_seconds'] for r in _unique(results, ablations)) / 60:.0f} minutes of training "
        f"in all ({len(_unique(results, ablations))} runs, runs shared between tables trained once).",
        "",
        "## SphereDepth vs an equirectangular UNet vs a constant",
        "",
        *_table_head(),
        _metric_row("SphereDepth (MeshConv UNet, MR 3, TR 2)", sphere, "equirect"),
        _metric_row("Equirect UNet (Conv2d, same stages, same parameter count)", equirect, "equirect"),
        _metric_row("constant median depth", sphere, "equirect", pick=lambda r: r["evaluation"]["methods"]["constant median"]),
        "",
        f"Parameters: SphereDepth {sphere[0]['profile']['parameters']:,}, "
        f"Equirect UNet {equirect[0]['profile']['parameters']:,}. They match in parameters, not in compute: "
        f"a training step (batch 4) costs {sphere[0]['profile']['train_flops'] / 1e9:.2f} GFLOP for SphereDepth, "
        f"whose first stage runs on {20 * 4 ** model['mr']:,} faces carrying {4 ** model['tr']} samples each, and "
        f"{equirect[0]['profile']['train_flops'] / 1e9:.2f} GFLOP for the equirect UNet, whose first stage "
        f"convolves all {data['height'] * data['width']:,} pixels ({sphere[0]['profile']['train'] * 1e3:.0f} ms "
        f"against {equirect[0]['profile']['train'] * 1e3:.0f} ms per step here). The MR/TR ablation below shows how "
        "much SphereDepth gains from a finer mesh at the same image resolution.",
        "",
        "### Polar regions (|latitude| > 60°) and the seam",
        "",
        *_table_head(),
        _metric_row("SphereDepth", sphere, "polar"),
        _metric_row("Equirect UNet", equirect, "polar"),
        "",
        "Seam: the mean jump of the predicted depth between the first and the last column (0° / 360°), over "
        "the ground truth's own jump there (1.0 = as continuous as the scene; the scenes are continuous, "
        "so the ground truth's jump is one pixel's worth of change):",
        "",
        "| method | runs | predicted jump (m) | ground-truth jump (m) | ratio |",
        "|---|---:|---:|---:|---:|",
    ]
    for label, rs in (("SphereDepth", sphere), ("Equirect UNet", equirect)):
        seam = [_method(r)["seam"] for r in rs]
        lines.append(f"| {label} | {len(rs)} | {_mean_std([s['pred_jump'] for s in seam])} | "
                     f"{_mean_std([s['gt_jump'] for s in seam])} | {_mean_std([s['ratio'] for s in seam])} |")

    def mean(rs, grid, k):
        return float(np.mean([_method(r)[grid][k] for r in rs]))

    verdicts = []
    for grid, what in (("equirect", "overall"), ("polar", "in the polar regions")):
        ours, theirs = mean(sphere, grid, "MRE"), mean(equirect, grid, "MRE")
        verdicts.append(f"- {what.capitalize()}: SphereDepth's MRE is {ours:.4f} against the equirect UNet's "
                        f"{theirs:.4f}: the sphere {'wins' if ours < theirs else 'does not win'} here.")
    s_ratio = float(np.mean([_method(r)["seam"]["ratio"] for r in sphere]))
    e_ratio = float(np.mean([_method(r)["seam"]["ratio"] for r in equirect]))
    verdicts.append(f"- Seam: jump ratio {s_ratio:.2f} (sphere) vs {e_ratio:.2f} (equirect): "
                    + ("the sphere model is the more continuous across 0/360 degrees."
                       if s_ratio < e_ratio else "the sphere model is not the more continuous here."))

    lines += ["", "## Ablations (one run each)", ""]
    for group, title, claim in (("kernel", "Kernel (paper Table 3)", True), ("labelling", "Slot labelling", False),
                                ("loss", "Loss (paper Table 2)", True)):
        lines += [f"### {title}", "", *_table_head(group)]
        for label, r in ablations[group].items():
            lines.append(_metric_row(label, [r], "equirect"))
        lines.append("")
        first, *others = ablations[group].items()
        for label, r in others:
            a, b = _method(first[1])["equirect"]["MRE"], _method(r)["equirect"]["MRE"]
            if claim:  # the paper found its choice (listed first) better
                said = "as the paper found" if _better(a, b, "MRE") else "not as the paper found"
            else:
                said = f"{first[0] if _better(a, b, 'MRE') else label} is better"
            verdicts.append(f"- {title}: {first[0]} MRE {a:.4f} vs {label} {b:.4f} ({said}; one run).")
    lines += ["### Mesh and triangle resolution (paper Table 4)", "",
              "Time: median of 3 calls at batch 4 on this CPU; memory: peak extra resident memory of a training "
              "step in a fresh process.", "",
              "| MR, TR | forward (ms) | train step (ms) | memory (MiB) | parameters | MRE | MAE | RMSE |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for label, r in ablations["resolution"].items():
        p, m = r["profile"], _method(r)["equirect"]
        lines.append(f"| {label} | {p['forward'] * 1e3:.1f} | {p['train'] * 1e3:.1f} | {p['memory_mib']:.0f} | "
                     f"{p['parameters']:,} | {m['MRE']:.4f} | {m['MAE']:.4f} | {m['RMSE']:.4f} |")
    lines += ["", "## What holds here", "", *verdicts, "",
              "One or three short CPU runs on synthetic rooms are weak evidence: a difference smaller than the "
              "spread above is not a finding.", "", "## Figures", ""]
    for caption, path in figures:
        lines += [f"![{caption}]({path})", "", f"*{caption}*", ""]
    text = "\n".join(lines) + "\n"
    atomic_write_bytes(out, text.encode())
    return text


def make_figures(results: dict[str, list[dict]], out_root: Path, fig_dir: Path, config_dir: Path
                 ) -> list[tuple[str, str]]:
    """Training curves, RGB | GT | ours | baseline panels and top-down point-cloud views (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .data import SyntheticPanoramas
    from .inference import DepthPredictor
    from .pointcloud import equirect_to_points
    from .visualize import depth_panel

    fig_dir.mkdir(parents=True, exist_ok=True)
    figures = []

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for label, rs in results.items():
        for i, r in enumerate(rs):
            epochs = [h["epoch"] for h in r["history"]]
            axes[0].plot(epochs, [h["train_loss"] for h in r["history"]], color=f"C{list(results).index(label)}",
                         alpha=0.8, label=label if i == 0 else None)
            axes[1].plot(epochs, [h["equirect"]["MRE"] for h in r["history"]],
                         color=f"C{list(results).index(label)}", alpha=0.8, label=label if i == 0 else None)
    axes[0].set(xlabel="epoch", ylabel="training loss (multi-scale log)", title="training")
    axes[1].set(xlabel="epoch", ylabel="validation MRE", title="validation")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(fig_dir / "training_curves.png", dpi=110)
    plt.close(fig)
    figures.append(("Training loss and validation MRE per epoch, every seed", "figures/training_curves.png"))

    first = {label: rs[0] for label, rs in results.items()}
    predictors = {label: DepthPredictor(out_root / r["name"] / "best.pt") for label, r in first.items()}
    cfg = load_config(config_dir / "synthetic.yaml")
    test = SyntheticPanoramas("test", seed=first["SphereDepth"]["seed"], sizes=tuple(cfg["data"]["synthetic_sizes"]),
                              height=cfg["data"]["height"], width=cfg["data"]["width"])
    rows, clouds = [], []
    for i in range(3):
        rgb, gt = test.read(i)
        preds = [p.predict(rgb) for p in predictors.values()]
        rows.append(depth_panel(rgb, gt, preds))
        if i == 0:
            clouds = [("ground truth", gt)] + list(zip(predictors, preds))
            cloud_rgb = rgb
    panel = np.concatenate(rows, axis=0)
    fig = plt.figure(figsize=(12, 4.5))
    plt.imshow(panel)
    plt.axis("off")
    plt.title("RGB | ground truth | " + " | ".join(predictors) + "   (invalid depth in red)")
    fig.savefig(fig_dir / "panels.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    figures.append(("Test panoramas: RGB | GT | SphereDepth | Equirect UNet, one colour scale per row", "figures/panels.png"))

    fig, axes = plt.subplots(1, len(clouds), figsize=(4 * len(clouds), 4))
    for ax, (label, depth) in zip(axes, clouds):
        shown = np.where(clouds[0][1] > 0, depth, 0)  # the pixels with ground truth, for every cloud
        pts, col = equirect_to_points(shown, cloud_rgb, z_up=True)
        keep = pts[:, 2] < np.percentile(pts[:, 2], 80)  # drop the ceiling, as the paper's figures do
        ax.scatter(pts[keep, 0], pts[keep, 1], c=col[keep] / 255.0, s=1)
        ax.set(title=label, aspect="equal", xlabel="x (m)", ylabel="y (m)")
    fig.suptitle("Point clouds seen from above (ceiling removed)")
    fig.tight_layout()
    fig.savefig(fig_dir / "point_clouds.png", dpi=110)
    plt.close(fig)
    figures.append(("The first test panorama's point cloud from above: ground truth, SphereDepth, Equirect UNet",
                    "figures/point_clouds.png"))
    return figures


def run_study(config_dir: Path, out_root: Path, report: Path, command: str, machine: str,
              seeds: list[int] | None = None, budget: list[str] | None = None) -> str:
    study = yaml.safe_load((config_dir / "results.yaml").read_text())
    study["config_dir"] = str(config_dir)
    if seeds is not None:
        study["seeds"] = seeds
    if budget is not None:
        study["budget"] = budget
    budget = list(study["budget"])

    def one(spec: dict, seed: int) -> dict:
        return run(config_dir, out_root, spec["config"], budget + list(spec.get("set", [])), seed)

    results = {label: [one(spec, s) for s in study["seeds"]] for label, spec in study["main"].items()}
    ablations = {group: {label: one(spec, study["seeds"][0]) for label, spec in runs.items()}
                 for group, runs in study["ablations"].items()}
    figures = make_figures(results, out_root, report.parent / "figures", config_dir)
    return write_report(study, results, ablations, report, command, machine, figures)


__all__ = ["run", "run_study", "write_report"]
