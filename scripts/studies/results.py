"""docs/results.md: train and evaluate the runs of ``configs/results.yaml`` and report what holds.

The study file names every row: ``main`` rows are trained with every seed (``role: ours`` is the
model under test, ``role: baseline`` the 2-D baselines it must beat at equal or lower FLOPs, any
other role a reference), ``ablations`` are groups of one-seed rows whose first row is the reference.
Each run is trained by :class:`sphgnn.training.Trainer`, evaluated on the test split by
:func:`sphgnn.training.evaluate_checkpoint` (sphere models with both output
interpolations) and profiled in a fresh process; its ``results.json`` makes the whole study
resumable (a finished run is never trained again).
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import yaml

from sphgnn import mesh
from sphgnn._io import atomic_write_bytes
from sphgnn.data import SyntheticPanoramas
from sphgnn.inference import DepthPredictor
from sphgnn.metrics import HIGHER_IS_BETTER, METRICS
from sphgnn.pointcloud import equirect_to_points
from sphgnn.training import INTERPOLATIONS, Config, Trainer, evaluate_checkpoint, load_config
from sphgnn.training.checkpoint import checkpoint_config, load_checkpoint
from sphgnn.training.evaluation import CONSTANT
from sphgnn.training.precision import PRECISIONS
from sphgnn.visualize import depth_panel

from .profiling import profile_in_subprocess


def run_name(config_dir: Path, config: str, overrides: list[str], seed: int) -> str:
    """The folder of one run: the config's stem, a digest of the whole resolved config (so that
    editing a config file, not only the overrides, makes a new run), the seed."""
    resolved = _resolve(config_dir, config, overrides, seed).to_dict()
    del resolved["output"]
    digest = hashlib.sha1(json.dumps(resolved, sort_keys=True).encode()).hexdigest()[:8]
    return f"{Path(config).stem}_{digest}_seed{seed}"


def _resolve(config_dir: Path, config: str, overrides: list[str], seed: int) -> Config:
    return load_config(
        config_dir / config, [*overrides, f"seed={seed}", f"data.synthetic_seed={seed}"]
    )


def run_config(
    config_dir: Path, out_root: Path, config: str, overrides: list[str], seed: int
) -> Config:
    """The resolved config of one run of the study."""
    name = run_name(config_dir, config, overrides, seed)
    return load_config(
        config_dir / config,
        [
            *overrides,
            f"seed={seed}",
            f"data.synthetic_seed={seed}",
            f"output.dir={out_root}",
            f"output.name={name}",
        ],
    )


def run(config_dir: Path, out_root: Path, config: str, overrides: list[str], seed: int) -> dict:
    """Train, evaluate (with the constant baseline) and profile one run, or read its saved
    results."""
    name = run_name(config_dir, config, overrides, seed)
    done = out_root / name / "results.json"
    if done.is_file():
        return json.loads(done.read_text())
    cfg = run_config(config_dir, out_root, config, overrides, seed)
    start = time.perf_counter()
    last = out_root / name / "last.pt"  # a run killed before it finished continues
    trainer = Trainer(cfg, resume=last if last.is_file() else None, progress=False)
    trainer.fit()
    train_seconds = time.perf_counter() - start
    best = out_root / name / "best.pt"
    evaluation = evaluate_checkpoint(best, "test", out_dir=out_root / name / "eval", baseline=True)
    interpolations = {}
    # the run's own interpolation was just evaluated; add the other
    if cfg.model.name == "spheredepth":
        for mode in INTERPOLATIONS:
            interpolations[mode] = (
                _method(evaluation)
                if mode == cfg.model.interpolation
                else _method(
                    evaluate_checkpoint(
                        best, "test", out_dir=out_root / name / f"eval_{mode}", interpolation=mode
                    )
                )
            )
    result = {
        "name": name,
        "config": config,
        "overrides": overrides,
        "seed": seed,
        "train_seconds": train_seconds,
        "evaluation": evaluation,
        "interpolations": interpolations,
        "history": trainer.history,
        "profile": profile_in_subprocess(cfg),
    }
    atomic_write_bytes(done, json.dumps(result, indent=1).encode())
    return result


def add_precisions(out_root: Path, result: dict) -> dict:
    """The run's test metrics and batch-1 forward time in fp32 and bf16 (autocast), added to its
    ``results.json`` once (sphere models)."""
    if "precisions" in result:
        return result
    best = out_root / result["name"] / "best.pt"
    cfg = checkpoint_config(load_checkpoint(best), best)
    result["precisions"] = {}
    for precision in PRECISIONS:
        evaluation = evaluate_checkpoint(
            best,
            "test",
            out_dir=out_root / result["name"] / f"eval_{precision}",
            precision=precision,
        )
        timing = profile_in_subprocess(cfg, batch=1, repeat=5, precision=precision)
        result["precisions"][precision] = {**_method(evaluation), "forward": timing["forward"]}
    atomic_write_bytes(
        out_root / result["name"] / "results.json", json.dumps(result, indent=1).encode()
    )
    return result


def _method(evaluation: dict) -> dict:
    """The trained model's evaluation (not the constant baseline's)."""
    return next(v for k, v in evaluation["methods"].items() if k != CONSTANT)


def _values(results: list[dict], grid: str, metric: str) -> list[float]:
    if grid == "seam":
        return [_method(r["evaluation"])["seam"]["ratio"] for r in results]
    return [_method(r["evaluation"])[grid][metric] for r in results]


def _mean_std(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.4f}"
    return f"{np.mean(values):.4f} ± {np.std(values, ddof=1):.4f}"


def _table_head(first: str, extra: tuple[str, ...] = ()) -> list[str]:
    cols = (*METRICS, *extra)
    return [f"| {first} | runs | " + " | ".join(cols) + " |", "|---|---:|" + "---:|" * len(cols)]


def _metric_cells(results: list[dict], grid: str, pick=None) -> str:
    pick = pick or (lambda r: _method(r["evaluation"]))
    return " | ".join(_mean_std([pick(r)[grid][k] for r in results]) for k in METRICS)


def _compute_cells(result: dict) -> str:
    p = result["profile"]
    return f"{p['parameters']:,} | {_flops(result) / 1e9:.3f} | {p['train'] * 1e3:.0f}"


def _flops(result: dict) -> float:
    """Matrix-product FLOPs of one forward pass of one panorama."""
    return result["profile"]["forward_flops"] / result["profile"]["batch"]


def _better(a: float, b: float, metric: str) -> bool:
    return a > b if metric in HIGHER_IS_BETTER else a < b


def _unique(groups: list[list[dict]]) -> list[dict]:
    return list({r["name"]: r for rs in groups for r in rs}.values())


def compare(ours: list[dict], theirs: list[dict], grid: str, metric: str) -> tuple[bool, str]:
    """Whether ``ours`` beats ``theirs`` by more than the spread over seeds, and the sentence saying
    so.

    The margin must exceed the sum of both standard deviations (a difference inside the seed spread
    is not a finding). ``grid`` is ``equirect``, ``polar`` or ``seam`` (the jump ratio, lower is
    better).
    """
    a, b = _values(ours, grid, metric), _values(theirs, grid, metric)
    spread = (np.std(a, ddof=1) + np.std(b, ddof=1)) if len(a) > 1 and len(b) > 1 else 0.0
    higher = metric in HIGHER_IS_BETTER and grid != "seam"
    margin = (np.mean(a) - np.mean(b)) if higher else (np.mean(b) - np.mean(a))
    wins = margin > spread
    what = (
        "seam jump ratio"
        if grid == "seam"
        else f"{metric} ({'overall' if grid == 'equirect' else 'polar caps'})"
    )
    verdict = "wins" if wins else ("ahead within the spread" if margin > 0 else "loses")
    return wins, (
        f"{what}: {np.mean(a):.4f} vs {np.mean(b):.4f}, margin {margin:+.4f} against a spread of "
        f"{spread:.4f}: {verdict}"
    )


def _main_section(
    main: dict[str, list[dict]], roles: dict[str, str]
) -> tuple[list[str], list[str]]:
    lines = [
        "## The sphere against the 2-D baselines",
        "",
        *_table_head("method", ("parameters", "GFLOP / forward", "train step (ms)")),
    ]
    for label, rs in main.items():
        lines.append(
            f"| {label} | {len(rs)} | {_metric_cells(rs, 'equirect')} | {_compute_cells(rs[0])} |"
        )
    first = next(iter(main.values()))
    constant = _metric_cells(first, "equirect", pick=lambda r: r["evaluation"]["methods"][CONSTANT])
    lines += [
        f"| constant median depth | {len(first)} | {constant} | 0 | 0 | 0 |",
        "",
        "GFLOP / forward: matrix-product FLOPs of one forward pass of one panorama (batch 1; "
        "`torch.utils.flop_counter`); train step: median wall time of a batch-4 step on this CPU.",
        "",
        "### Polar caps (|latitude| > 60°)",
        "",
        *_table_head("method"),
    ]
    for label, rs in main.items():
        lines.append(f"| {label} | {len(rs)} | {_metric_cells(rs, 'polar')} |")
    lines += [
        "",
        "### Seam",
        "",
        "The mean jump of the predicted depth between the first and the last column (0° / 360°), "
        "over the ground truth's own jump there (1.0 = as continuous as the scene):",
        "",
        "| method | runs | predicted jump (m) | ground-truth jump (m) | ratio |",
        "|---|---:|---:|---:|---:|",
    ]
    for label, rs in main.items():
        seam = [_method(r["evaluation"])["seam"] for r in rs]
        lines.append(
            f"| {label} | {len(rs)} | {_mean_std([s['pred_jump'] for s in seam])} | "
            f"{_mean_std([s['gt_jump'] for s in seam])} | {_mean_std([s['ratio'] for s in seam])} |"
        )

    verdicts, beaten = [], []
    ours_label = next(label for label, role in roles.items() if role == "ours")
    ours = main[ours_label]
    flops = _flops(ours[0])
    for label, rs in main.items():
        if roles[label] != "baseline":
            continue
        matched = _flops(rs[0]) >= flops
        checks = [
            compare(ours, rs, grid, metric)
            for grid, metric in (
                ("equirect", "MRE"),
                ("equirect", "delta1"),
                ("polar", "MRE"),
                ("polar", "delta1"),
                ("seam", "ratio"),
            )
        ]
        won = all(w for w, _ in checks)
        if won and matched:
            beaten.append(label)
        cost = f"{ours_label} costs {flops / _flops(rs[0]):.2f}x its FLOPs" + (
            "" if matched else ": not a compute-matched comparison (the baseline is cheaper)"
        )
        verdicts.append(
            f"- Against {label} ({cost}): "
            + ("**beaten on every measure**" if won else "**not beaten on every measure**")
            + "."
        )
        verdicts += [f"  - {sentence}" for _, sentence in checks]
    baselines = [label for label, role in roles.items() if role == "baseline"]
    best = min(baselines, key=lambda label: np.mean(_values(main[label], "equirect", "MRE")))
    headline = (
        f"**Verdict.** {ours_label} beats {len(beaten)} of the {len(baselines)} 2-D baselines "
        f"at equal or higher FLOPs on every measure (MRE and delta1 overall and in the polar caps, "
        f"and the seam)"
        + (f": {', '.join(beaten)}." if beaten else ".")
        + f" The best 2-D baseline by MRE is {best} "
        f"({np.mean(_values(main[best], 'equirect', 'MRE')):.4f} "
        f"against {np.mean(_values(ours, 'equirect', 'MRE')):.4f})."
    )
    return lines, [headline, "", *verdicts]


def _interpolation_section(main: dict[str, list[dict]]) -> list[str]:
    rows = {label: rs for label, rs in main.items() if rs[0].get("interpolations")}
    if not rows:
        return []
    lines = [
        "### Output interpolation",
        "",
        "The same checkpoints written to the equirectangular grid with each face's value "
        "(`nearest`, the paper's facets) or interpolated across the faces of SR (`smooth`: "
        "barycentric over vertex averages):",
        "",
        *_table_head("method, interpolation"),
    ]
    for label, rs in rows.items():
        for mode in INTERPOLATIONS:
            cells = " | ".join(
                _mean_std([r["interpolations"][mode]["equirect"][k] for r in rs]) for k in METRICS
            )
            lines.append(f"| {label}, {mode} | {len(rs)} | {cells} |")
    every = [r for rs in rows.values() for r in rs]
    smoother = sum(
        r["interpolations"]["smooth"]["equirect"]["MRE"]
        < r["interpolations"]["nearest"]["equirect"]["MRE"]
        for r in every
    )
    return lines + ["", f"`smooth` has the lower MRE in {smoother} of {len(every)} runs.", ""]


def _precision_section(main: dict[str, list[dict]]) -> list[str]:
    rows = {label: rs for label, rs in main.items() if rs[0].get("precisions")}
    if not rows:
        return []
    lines = [
        "### bfloat16 inference",
        "",
        "The same checkpoints evaluated with `--precision bf16` (autocast: matrix products in "
        "bfloat16) and in float32; forward: median wall time of one panorama (batch 1) on this "
        "CPU, in a fresh process:",
        "",
        "| method, precision | runs | MRE | delta1 | forward (ms) |",
        "|---|---:|---:|---:|---:|",
    ]
    for label, rs in rows.items():
        for p in PRECISIONS:
            mre = _mean_std([r["precisions"][p]["equirect"]["MRE"] for r in rs])
            d1 = _mean_std([r["precisions"][p]["equirect"]["delta1"] for r in rs])
            ms = np.median([r["precisions"][p]["forward"] for r in rs]) * 1000
            lines.append(f"| {label}, {p} | {len(rs)} | {mre} | {d1} | {ms:.1f} |")
    every = [r for rs in rows.values() for r in rs]
    d_mre = max(
        abs(
            r["precisions"]["bf16"]["equirect"]["MRE"] / r["precisions"]["fp32"]["equirect"]["MRE"]
            - 1
        )
        for r in every
    )
    d_d1 = max(
        abs(
            r["precisions"]["bf16"]["equirect"]["delta1"]
            - r["precisions"]["fp32"]["equirect"]["delta1"]
        )
        for r in every
    )
    speed = np.median(
        [r["precisions"]["fp32"]["forward"] / r["precisions"]["bf16"]["forward"] for r in every]
    )
    return lines + [
        "",
        f"Largest change over {len(every)} runs: MRE {100 * d_mre:.2f}% (relative), delta1 "
        f"{d_d1:.4f} (absolute); bf16 forward {speed:.2f}x as fast (median).",
        "",
    ]


def _geometry_section(settings: tuple[tuple[int, int], ...] = ((3, 2), (4, 1))) -> list[str]:
    """Where north and the packed samples fall in the slot frames of each labelling (computed
    here)."""
    lines = [
        "### Slot frames: north and the packed samples",
        "",
        "North in each face's frame (`sphgnn.mesh.north_deviation`: the angle from the face's up, "
        "its frame up turned by 180° for inverted faces, to the local north) and how far packed "
        "sample k wanders between faces (`sphgnn.mesh.subface_spread`, largest angle from its "
        "circular mean; index order: descendant f·4^TR + k, what the packing was before it "
        "followed the frames):",
        "",
        "| labelling | MR, TR | max abs north angle | 30° bins holding north "
        "| sample spread, frame order | sample spread, index order |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for labelling in mesh.LABELLINGS:
        for mr, tr in settings:
            dev = mesh.north_deviation(mr, labelling)
            bins = len(np.unique(np.floor((dev + 180) / 30) % 12))
            n = mesh.num_faces(mr + tr)
            lines.append(
                f"| {labelling} | {mr}, {tr} | {np.abs(dev).max():.1f}° | {bins} of 12 | "
                f"{mesh.subface_spread(mr, tr, labelling).max():.1f}° | "
                f"{mesh.subface_spread(mr, tr, labelling, order=np.arange(n)).max():.1f}° |"
            )
    return lines + [
        "",
        "The poles: north is taken at each face centre, so the five faces around the north "
        "pole vertex have it as apex (upright) and the five around the south pole have the edge "
        "opposite it on top (inverted); no face centre lies on a pole.",
        "",
    ]


def _ablation_section(ablations: dict[str, dict[str, dict]]) -> tuple[list[str], list[str]]:
    lines, verdicts = ["## Ablations (one run each)", ""], []
    for group, rows in ablations.items():
        lines += [
            f"### {group}",
            "",
            *_table_head("row", ("parameters", "GFLOP / forward", "train step (ms)")),
        ]
        for label, r in rows.items():
            lines.append(
                f"| {label} | 1 | {_metric_cells([r], 'equirect')} | {_compute_cells(r)} |"
            )
        lines.append("")
        (ref_label, ref), *others = rows.items()
        a = _method(ref["evaluation"])["equirect"]["MRE"]
        for label, r in others:
            b = _method(r["evaluation"])["equirect"]["MRE"]
            verdicts.append(
                f"- {group}: {ref_label} MRE {a:.4f} vs {label} {b:.4f} "
                f"({ref_label if _better(a, b, 'MRE') else label} is better; one run)."
            )
    return lines, verdicts


def write_report(
    study: dict,
    main: dict[str, list[dict]],
    ablations: dict[str, dict[str, dict]],
    out: Path,
    command: str,
    machine: str,
    figures: list[tuple[str, str]],
) -> str:
    """docs/results.md from the finished runs (also returned as text)."""
    roles = {label: spec.get("role", "reference") for label, spec in study["main"].items()}
    first = next(iter(main.values()))[0]
    data = load_config(Path(study["config_dir"]) / first["config"], first["overrides"]).data
    sizes = " / ".join(
        f"{n} {split}" for n, split in zip(data.synthetic_sizes, ("train", "val", "test"))
    )
    seeds = study["seeds"]
    every = _unique([*main.values(), *[list(g.values()) for g in ablations.values()]])
    main_lines, verdicts = _main_section(main, roles)
    ablation_lines, ablation_verdicts = _ablation_section(ablations)
    lines = [
        f"# {study.get('title', 'Results')}",
        "",
        f"Produced by `{command}` on {time.strftime('%Y-%m-%d')} ({machine}). "
        f"Synthetic indoor scenes (`sphgnn.data.SyntheticPanoramas`, {sizes} panoramas at "
        f"{data.height}x{data.width}, a new scene set per seed), the budget "
        f"`{' '.join(study['budget'])}` for every run, best validation checkpoint, test split. "
        f"Main rows: {len(seeds)} runs each (seeds {', '.join(map(str, seeds))}), "
        f"mean ± standard deviation; ablations: one run (seed {seeds[0]}). Metrics as the paper's "
        f"Table 5 (equirectangular grid at the ground truth's resolution, "
        f"{data.min_depth:g} < gt <= {data.max_depth:g} m).",
        "",
        f"CPU budget: {sum(r['train_seconds'] for r in every) / 60:.0f} minutes of training in all "
        f"({len(every)} runs; a run shared between tables is trained once).",
        "",
        *main_lines,
        "",
        *_interpolation_section(main),
        *_precision_section(main),
        *ablation_lines,
        *_geometry_section(),
        "## What holds here",
        "",
        "A claim needs a margin beyond the sum of both rows' standard deviations over seeds.",
        "",
        *verdicts,
        *ablation_verdicts,
        "",
        "One run of an ablation is weak evidence: a difference smaller than the main rows' spread "
        "is not a finding.",
        "",
        "## Figures",
        "",
    ]
    for caption, path in figures:
        lines += [f"![{caption}]({path})", "", f"*{caption}*", ""]
    text = "\n".join(lines) + "\n"
    atomic_write_bytes(out, text.encode())
    return text


def make_figures(
    main: dict[str, list[dict]], out_root: Path, fig_dir: Path, config_dir: Path
) -> list[tuple[str, str]]:
    """Training curves, RGB | GT | each main row panels and top-down point-cloud views (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir.mkdir(parents=True, exist_ok=True)
    figures = []

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for c, (label, rs) in enumerate(main.items()):
        for i, r in enumerate(rs):
            epochs = [h["epoch"] for h in r["history"]]
            kw = {"color": f"C{c}", "alpha": 0.8, "label": label if i == 0 else None}
            axes[0].plot(epochs, [h["train_loss"] for h in r["history"]], **kw)
            axes[1].plot(epochs, [h["equirect"]["MRE"] for h in r["history"]], **kw)
    axes[0].set(xlabel="epoch", ylabel="training loss (multi-scale log)", title="training")
    axes[1].set(xlabel="epoch", ylabel="validation MRE", title="validation")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(fig_dir / "training_curves.png", dpi=110)
    plt.close(fig)
    figures.append(
        (
            "Training loss and validation MRE per epoch, every seed of every main row",
            "figures/training_curves.png",
        )
    )

    firsts = {label: rs[0] for label, rs in main.items()}
    predictors = {
        label: DepthPredictor(out_root / r["name"] / "best.pt") for label, r in firsts.items()
    }
    first = next(iter(firsts.values()))
    d = run_config(config_dir, out_root, first["config"], first["overrides"], first["seed"]).data
    test = SyntheticPanoramas(
        "test",
        seed=d.synthetic_seed,
        sizes=tuple(d.synthetic_sizes),
        height=d.height,
        width=d.width,
    )
    rows, clouds = [], []
    for i in range(min(3, len(test))):
        rgb, gt = test.read(i)
        preds = [p.predict(rgb) for p in predictors.values()]
        rows.append(depth_panel(rgb, gt, preds))
        if i == 0:
            clouds = [("ground truth", gt)] + list(zip(predictors, preds))
            cloud_rgb = rgb
    fig = plt.figure(figsize=(14, 4.5))
    plt.imshow(np.concatenate(rows, axis=0))
    plt.axis("off")
    plt.title(
        "RGB | ground truth | " + " | ".join(predictors) + "   (invalid depth in red)", fontsize=7
    )
    fig.savefig(fig_dir / "panels.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    figures.append(
        (
            "Test panoramas of the evaluated split: RGB | GT | every main row (first seed), "
            "one colour scale per row",
            "figures/panels.png",
        )
    )

    fig, axes = plt.subplots(1, len(clouds), figsize=(3.5 * len(clouds), 3.8))
    for ax, (label, depth) in zip(axes, clouds):
        shown = np.where(
            clouds[0][1] > 0, depth, 0
        )  # the pixels with ground truth, for every cloud
        pts, col = equirect_to_points(shown, cloud_rgb, z_up=True)
        keep = pts[:, 2] < np.percentile(
            pts[:, 2], 80
        )  # drop the ceiling, as the paper's figures do
        ax.scatter(pts[keep, 0], pts[keep, 1], c=col[keep] / 255.0, s=1)
        ax.set_title(label, fontsize=7)
        ax.set(aspect="equal", xlabel="x (m)", ylabel="y (m)")
    fig.suptitle("Point clouds seen from above (ceiling removed)")
    fig.tight_layout()
    fig.savefig(fig_dir / "point_clouds.png", dpi=110)
    plt.close(fig)
    figures.append(
        (
            "The first test panorama's point cloud from above: ground truth and every main row",
            "figures/point_clouds.png",
        )
    )
    return figures


def run_study(
    config_dir: Path,
    out_root: Path,
    report: Path,
    command: str,
    machine: str,
    seeds: list[int] | None = None,
    budget: list[str] | None = None,
) -> str:
    """Train (or read back) every run of ``config_dir/results.yaml``, write ``report`` and its
    figures."""
    study = yaml.safe_load((config_dir / "results.yaml").read_text())
    study["config_dir"] = str(config_dir)
    if seeds is not None:
        study["seeds"] = seeds
    if budget is not None:
        study["budget"] = budget
    roles = [spec.get("role") for spec in study["main"].values()]
    if roles.count("ours") != 1:
        raise ValueError("configs/results.yaml: exactly one main row must have role: ours")
    budget = list(study["budget"])

    def one(spec: dict, seed: int) -> dict:
        return run(config_dir, out_root, spec["config"], budget + list(spec.get("set", [])), seed)

    main = {label: [one(spec, s) for s in study["seeds"]] for label, spec in study["main"].items()}
    main = {  # sphere models: also evaluated and timed in bf16
        label: [add_precisions(out_root, r) if r["interpolations"] else r for r in rs]
        for label, rs in main.items()
    }
    ablations = {
        group: {label: one(spec, study["seeds"][0]) for label, spec in rows.items()}
        for group, rows in study["ablations"].items()
    }
    figures = make_figures(main, out_root, report.parent / "figures", config_dir)
    return write_report(study, main, ablations, report, command, machine, figures)


__all__ = ["compare", "run", "run_config", "run_name", "run_study", "write_report"]
