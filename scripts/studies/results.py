"""docs/results.md: train and evaluate the runs of ``configs/results.yaml`` and report what holds.

The study file names every row: ``main`` rows are trained with every seed (each ``role: ours``
row is a model under test, ``role: baseline`` the 2-D baselines it must beat at equal or lower
FLOPs, any other role a reference), ``ablations`` are groups of rows trained on the group's seeds
whose first row is the reference. Rows that share a seed share its scene set, so every verdict is
paired by seed (:mod:`studies.paired`).

Each run is trained by :class:`sphgnn.training.Trainer`, evaluated on the test split by
:func:`sphgnn.runtime.evaluate_checkpoint` (sphere-head models with both output interpolations;
every model again with the camera tilted by each of the study's ``tilts``). Each *row* is
profiled once, in a fresh process, when the report is written (``store/profiles/``): a row's
FLOPs and step time do not depend on its seed, and timing apart from training keeps the
measurement quiet. A run's results land in the *store* (``docs/results/runs/<run>.json``,
committed), which makes the study resumable across sessions: a stored run is never trained
again, and ``--report-only`` writes the report from what is stored, naming the runs still
missing.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
import yaml

from sphgnn import mesh
from sphgnn._io import atomic_write_bytes
from sphgnn.data import SyntheticPanoramas
from sphgnn.inference import DepthPredictor
from sphgnn.metrics import HIGHER_IS_BETTER, METRICS
from sphgnn.pointcloud import equirect_to_points
from sphgnn.runtime import INTERPOLATIONS, Config, evaluate_checkpoint, load_config
from sphgnn.runtime.checkpoint import checkpoint_config, load_checkpoint
from sphgnn.runtime.config import config_changes
from sphgnn.runtime.evaluation import CONSTANT
from sphgnn.runtime.precision import PRECISIONS
from sphgnn.training import Trainer
from sphgnn.training.lock import RunLock, RunLockedError
from sphgnn.visualize import depth_panel

from .paired import MIN_SEEDS, RULE, paired
from .profiling import profile_in_subprocess

NAME_REFERENCE = {"data": {"rotation_degrees": 0.0}}
"""The defaults changed since the study's first runs, at their values then: run names are drawn
against :class:`~sphgnn.runtime.Config`'s defaults with these, so that a new default renames no
stored run (the study's budget pins the old value where its rows need it)."""


def run_name(config_dir: Path, config: str, overrides: list[str], seed: int) -> str:
    """The folder of one run: the config's stem, a digest of every resolved value that differs
    from :class:`~sphgnn.runtime.Config`'s defaults as :data:`NAME_REFERENCE` keeps them (so that
    editing a config file, not only the overrides, makes a new run, while a new config key whose
    default keeps the old behaviour, or a changed default, keeps every stored run's name), the
    seed."""
    reference = Config.from_dict(NAME_REFERENCE)
    changes = config_changes(reference, _resolve(config_dir, config, overrides, seed))
    changed = {k: new for k, (_, new) in changes.items() if not k.startswith("output.")}
    digest = hashlib.sha1(json.dumps(changed, sort_keys=True).encode()).hexdigest()[:8]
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


def run(
    config_dir: Path,
    out_root: Path,
    config: str,
    overrides: list[str],
    seed: int,
    store: Path,
    tilts: list[float] = (),
) -> dict:
    """Train and evaluate one run (with the constant baseline, and tilted by each of ``tilts``),
    or read its stored results (``store/<run>.json``); ``None`` while another study process
    (sharing ``out_root``) trains or evaluates it: it holds the run's claim,
    ``out_root/.claims/<run>/.lock``, from the start of training to the stored results."""
    name = run_name(config_dir, config, overrides, seed)
    done = store / f"{name}.json"
    if done.is_file():
        return json.loads(done.read_text())
    with _claim(out_root / ".claims" / name) as mine:
        if not mine:
            return None  # the other process stores it; this one's report names it pending
        if done.is_file():  # stored by the other process just before the claim
            return json.loads(done.read_text())
        cfg = run_config(config_dir, out_root, config, overrides, seed)
        last = out_root / name / "last.pt"  # a run killed before it finished continues
        trainer = Trainer(cfg, resume=last if last.is_file() else None, progress=False)
        trainer.fit()
        train_seconds = trainer.train_seconds  # every process's share of a resumed run
        threads = torch.get_num_threads()
        best = out_root / name / "best.pt"
        evaluation = evaluate_checkpoint(
            best, "test", out_dir=out_root / name / "eval", baseline=True
        )
        interpolations = {}
        # the run's own interpolation was just evaluated; add the other
        if _sphere_head(cfg):
            for mode in INTERPOLATIONS:
                interpolations[mode] = (
                    _method(evaluation)
                    if mode == cfg.model.interpolation
                    else _method(
                        evaluate_checkpoint(
                            best,
                            "test",
                            out_dir=out_root / name / f"eval_{mode}",
                            interpolation=mode,
                        )
                    )
                )
        tilted = {
            f"{deg:g}": _method(
                evaluate_checkpoint(
                    best, "test", out_dir=out_root / name / f"eval_tilt{deg:g}", tilt=deg
                )
            )
            for deg in tilts
        }
        result = {
            "name": name,
            "config": config,
            "overrides": overrides,
            "seed": seed,
            "train_seconds": train_seconds,
            "threads": threads,
            "evaluation": evaluation,
            "interpolations": interpolations,
            "tilts": tilted,
            "history": trainer.history,
        }
        atomic_write_bytes(done, json.dumps(result, indent=1).encode())
        return result


@contextlib.contextmanager
def _claim(path: Path) -> Iterator[bool]:
    """Hold the lock ``path/.lock`` for the block (``True``), or ``False`` when another live
    process holds it."""
    lock = RunLock(path)
    try:
        lock.acquire()
    except RunLockedError:
        yield False
        return
    try:
        yield True
    finally:
        lock.release()


def _overrides(budget: list[str], spec: dict) -> list[str]:
    """A row's overrides: the study's budget, its group's ``set``, its own ``set``."""
    return [*budget, *spec.get("group_set", []), *spec.get("set", [])]


def _groups(study: dict) -> dict[str, tuple[dict[str, dict], list[int]]]:
    """Each ablation group of ``study``: its rows' specs, each carrying the group's own ``set`` as
    ``group_set`` (after the budget, before the row's own: :func:`_overrides`), and its seeds (the
    study's first unless the group names its own)."""
    return {
        group: (
            {
                label: {**row, "group_set": spec.get("set", [])}
                for label, row in spec["rows"].items()
            },
            spec.get("seeds", study["seeds"][:1]),
        )
        for group, spec in study.get("ablations", {}).items()
    }


def study_run_names(config_dir: Path) -> dict[str, tuple[str, str, int]]:
    """Every run of ``config_dir/results.yaml``: its name -> ``(group, row, seed)`` (group
    ``"main"`` for the main table; a run shared by two rows is listed once)."""
    study = yaml.safe_load((config_dir / "results.yaml").read_text())
    budget, names = list(study["budget"]), {}
    tables = {"main": (study["main"], study["seeds"]), **_groups(study)}
    for group, (specs, seeds) in tables.items():
        for label, spec in specs.items():
            overrides = _overrides(budget, spec)
            for seed in seeds:
                names.setdefault(
                    run_name(config_dir, spec["config"], overrides, seed), (group, label, seed)
                )
    return names


def study_row_config(config_dir: Path, group: str, label: str) -> Config:
    """The resolved config (seed 0) of row ``label`` of the ablation ``group`` of
    ``config_dir/results.yaml``: the study's budget, the group's and the row's overrides."""
    study = yaml.safe_load((config_dir / "results.yaml").read_text())
    specs, _ = _groups(study).get(group, ({}, []))
    if label not in specs:
        raise ValueError(f"configs/results.yaml has no row {label!r} in the group {group!r}")
    spec = specs[label]
    return _resolve(config_dir, spec["config"], _overrides(list(study["budget"]), spec), 0)


def row_profile(
    config_dir: Path, config: str, overrides: list[str], store: Path, fresh: bool = False
) -> dict:
    """Parameters, forward FLOPs and step times of a row's model (seed 0's config), measured in a
    fresh process once and kept in ``store/profiles/`` (``fresh``: measure again)."""
    path = store / "profiles" / f"{run_name(config_dir, config, overrides, 0)}.json"
    if path.is_file() and not fresh:
        return json.loads(path.read_text())
    profile = profile_in_subprocess(run_config(config_dir, store, config, overrides, 0))
    atomic_write_bytes(path, json.dumps(profile, indent=1).encode())
    return profile


def _sphere_head(config: Config) -> bool:
    """Whether the model predicts on the sphere (and so has an output interpolation)."""
    m = config.model
    return m.name == "spheredepth" or (m.name == "fusion" and m.head == "sphere")


def add_precisions(out_root: Path, result: dict, store: Path) -> dict:
    """The run's test metrics and batch-1 forward time in fp32 and bf16 (autocast), added to its
    stored results once (sphere models)."""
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
    atomic_write_bytes(store / f"{result['name']}.json", json.dumps(result, indent=1).encode())
    return result


def _method(evaluation: dict) -> dict:
    """The trained model's evaluation (not the constant baseline's)."""
    return next(v for k, v in evaluation["methods"].items() if k != CONSTANT)


def _value(result: dict, grid: str, metric: str, tilt: str | None = None) -> float:
    """One run's measure: ``grid`` is ``equirect``, ``polar`` or ``seam`` (the jump ratio);
    ``tilt`` picks a tilted evaluation."""
    method = result["tilts"][tilt] if tilt else _method(result["evaluation"])
    return method["seam"]["ratio"] if grid == "seam" else method[grid][metric]


def _values(results: list[dict], grid: str, metric: str) -> list[float]:
    return [_value(r, grid, metric) for r in results]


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


MEASURES = (
    ("equirect", "MRE"),
    ("equirect", "delta1"),
    ("polar", "MRE"),
    ("polar", "delta1"),
    ("seam", "ratio"),
)
"""The measures of every main verdict: MRE and delta1 overall and in the polar caps, the seam."""


def _measure_name(grid: str, metric: str) -> str:
    if grid == "seam":
        return "seam jump ratio"
    return f"{metric} ({'overall' if grid == 'equirect' else 'polar caps'})"


def compare(
    ours: list[dict], theirs: list[dict], grid: str, metric: str, tilt: str | None = None
) -> tuple[str, str]:
    """The paired verdict of ``ours`` against ``theirs`` on one measure (runs paired by seed) and
    the sentence saying so: ``("wins" | "loses" | "tie" | "too few seeds", sentence)``.

    ``grid`` is ``equirect``, ``polar`` or ``seam`` (the jump ratio, lower is better); ``tilt``
    compares a tilted evaluation. The rule: :data:`studies.paired.RULE`.
    """
    higher = metric in HIGHER_IS_BETTER and grid != "seam"
    result = paired(
        {r["seed"]: _value(r, grid, metric, tilt) for r in ours},
        {r["seed"]: _value(r, grid, metric, tilt) for r in theirs},
        higher,
    )
    return result.verdict, result.sentence(_measure_name(grid, metric))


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

    verdicts = []
    baselines = [label for label, role in roles.items() if role == "baseline"]
    best = _best_baseline(main, roles)
    for ours_label in (label for label, role in roles.items() if role == "ours"):
        ours, beaten = main[ours_label], []
        flops = _flops(ours[0])
        lines_for = []
        for label in baselines:
            rs = main[label]
            matched = _flops(rs[0]) >= flops
            checks = [compare(ours, rs, grid, metric) for grid, metric in MEASURES]
            won = all(v == "wins" for v, _ in checks[:2]) and not any(
                v == "loses" for v, _ in checks[2:]
            )
            if won and matched:
                beaten.append(label)
            cost = f"{flops / _flops(rs[0]):.2f}x its FLOPs" + (
                "" if matched else ": not a compute-matched comparison (the baseline is cheaper)"
            )
            lines_for.append(
                f"- Against {label} ({cost}): "
                + ("**beaten**" if won else "**not beaten**")
                + " (MRE and delta1 overall won, the caps and the seam not lost)."
            )
            lines_for += [f"  - {sentence}" for _, sentence in checks]
        verdicts += [
            f"**{ours_label}** beats {len(beaten)} of the {len(baselines)} 2-D baselines at equal "
            "or higher FLOPs (wins MRE and delta1 overall, loses neither the polar caps nor the "
            "seam)" + (f": {', '.join(beaten)}." if beaten else "."),
            "",
            *lines_for,
            "",
        ]
    headline = (
        f"The best 2-D baseline by mean MRE is {best} "
        f"({np.mean(_values(main[best], 'equirect', 'MRE')):.4f})."
    )
    return lines, [headline, "", *verdicts]


def _against(
    label: str,
    ours: list[dict],
    theirs: list[dict],
    tilts: list[float],
    measures: tuple[tuple[str, str], ...] = MEASURES,
) -> str:
    """One sentence: what row ``label`` wins, ties and loses against ``theirs`` (paired by seed)
    on ``measures`` and on MRE at each tilt both evaluated, its FLOPs ratio and paired MRE."""
    checks = [(_measure_name(g, m), *compare(ours, theirs, g, m)) for g, m in measures]
    keys = [f"{t:g}" for t in tilts if all(f"{t:g}" in r.get("tilts", {}) for r in ours + theirs)]
    checks += [(f"MRE at {k}° tilt", *compare(ours, theirs, "equirect", "MRE", k)) for k in keys]
    by = {v: [] for v in ("wins", "tie", "loses", "too few seeds")}
    for what, verdict, _ in checks:
        by[verdict].append(what)
    n = len({r["seed"] for r in ours} & {r["seed"] for r in theirs})
    mre = paired(
        {r["seed"]: _value(r, "equirect", "MRE") for r in ours},
        {r["seed"]: _value(r, "equirect", "MRE") for r in theirs},
        higher_is_better=False,
    )
    flops = _flops(ours[0]) / _flops(theirs[0])
    said = "; ".join(
        f"{word} {', '.join(items)}"
        for word, items in (("wins", by["wins"]), ("ties", by["tie"]), ("loses", by["loses"]))
        if items
    )
    return (
        f"{label} ({flops:.2f}x the FLOPs), paired over {n} seeds: "
        f"{said or f'no verdict yet ({MIN_SEEDS} seeds needed)'}"
        f" (overall MRE {np.mean(mre.ours):.4f} against {np.mean(mre.theirs):.4f}, paired "
        f"improvement {mre.mean:+.4f} ± {mre.std:.4f})."
    )


def _best(rows: dict[str, list[dict]], labels: list[str]) -> str:
    """The row of ``labels`` with the lowest mean MRE."""
    return min(labels, key=lambda label: np.mean(_values(rows[label], "equirect", "MRE")))


def _best_baseline(main: dict[str, list[dict]], roles: dict[str, str]) -> str:
    """The main table's best 2-D baseline: its ``role: baseline`` row of lowest mean MRE."""
    return _best(main, [label for label, role in roles.items() if role == "baseline"])


def summary(main: dict[str, list[dict]], roles: dict[str, str], tilts: list[float]) -> str:
    """One paragraph: where each ``ours`` row beats the best 2-D baseline (by mean MRE), by how
    much, and where it does not, on every measure, level and tilted (the paired rule)."""
    best = _best_baseline(main, roles)
    parts = [
        _against(label, main[label], main[best], tilts)
        for label, role in roles.items()
        if role == "ours"
    ]
    return f"**In one paragraph.** Against the best 2-D baseline, {best}: " + " ".join(parts)


def _check_claim(claim: dict, ablations: dict) -> None:
    """Every group and row ``claim`` names is one of the study's (a misspelt name would drop its
    line from the report without a word)."""
    named = [*claim.get("groups", [])]
    default = claim.get("default")
    if default:
        named.append(default.get("group"))
    for group in named:
        if group not in ablations:
            raise ValueError(
                f"configs/results.yaml: claim names the group {group!r}, which is not one of the "
                f"ablations ({', '.join(map(repr, ablations))})"
            )
    if default and default.get("row") not in ablations[default["group"]]["rows"]:
        raise ValueError(
            f"configs/results.yaml: claim.default names the row {default.get('row')!r}, which is "
            f"not in the group {default['group']!r}"
        )


def claim_lines(
    claim: dict,
    main: dict[str, list[dict]],
    roles: dict[str, str],
    ablations: dict[str, dict[str, list[dict]]],
    tilts: list[float],
    config_dir: Path,
) -> list[str]:
    """The claim beyond the main table (``results.yaml``'s ``claim``): in each of its ``groups``,
    every sphere and fusion row against the group's best 2-D row (by mean MRE) on MRE and delta1,
    level and tilted; the ``default`` row (``{group, row}``) against the main table's best 2-D
    baseline on every measure; and what would be tried next (``next``, a list of sentences)."""
    lines = []
    for group in claim.get("groups", []):
        rows = ablations.get(group)
        if not rows:
            continue
        family = {label: _family(config_dir, rs[0]) for label, rs in rows.items()}
        grids = [label for label in rows if family[label] == "grid"]
        if not grids or len(grids) == len(rows):
            raise ValueError(
                f"configs/results.yaml: claim group {group!r} needs 2-D and other rows"
            )
        best = _best(rows, grids)
        parts = [
            _against(label, rs, rows[best], tilts, MEASURES[:2])
            for label, rs in rows.items()
            if family[label] != "grid"
        ]
        lines.append(f"- {group}: against its best 2-D row, {best}: " + " ".join(parts))
    default = claim.get("default")
    if default and (rs := ablations.get(default["group"], {}).get(default["row"])):
        best = _best_baseline(main, roles)
        lines.append(
            f"- The default, {default['row']}, against the main table's best 2-D baseline, "
            f"{best} (trained level): " + _against(default["row"], rs, main[best], tilts)
        )
    if not lines:
        return []
    untried = [f"- {item}" for item in claim.get("next", [])]
    return [
        "**Beyond the main table.**",
        "",
        *lines,
        "",
        *(["**Not tried yet.**", "", *untried, ""] if untried else []),
    ]


def _tilt_section(
    main: dict[str, list[dict]], roles: dict[str, str], tilts: list[float]
) -> list[str]:
    """MRE and delta1 of every main row with the camera level and tilted, and the paired verdicts
    of each ``ours`` row against the best 2-D baseline at each tilt."""
    keys = [f"{t:g}" for t in tilts]
    if not keys or not all(
        k in r.get("tilts", {}) for rs in main.values() for r in rs for k in keys
    ):
        return []
    heads = ["0°", *(f"{k}°" for k in keys)]
    lines = [
        "### A tilted camera",
        "",
        "The same checkpoints on the same test scenes with the camera turned by each angle about "
        "a horizontal axis of random azimuth (`evaluate --tilt DEG`; the axes are drawn from the "
        "run's seed and the image index, so every row of a seed sees the same tilts). Trained "
        "on level panoramas (random yaw and flip only):",
        "",
        "| method | runs | "
        + " | ".join(f"MRE {h}" for h in heads)
        + " | "
        + " | ".join(f"delta1 {h}" for h in heads)
        + " |",
        "|---|---:|" + "---:|" * (2 * len(heads)),
    ]
    for label, rs in main.items():
        cells = [
            _mean_std([_value(r, "equirect", metric, k or None) for r in rs])
            for metric in ("MRE", "delta1")
            for k in ("", *keys)
        ]
        lines.append(f"| {label} | {len(rs)} | " + " | ".join(cells) + " |")
    baselines = [label for label, role in roles.items() if role == "baseline"]
    lines.append("")
    for k in keys:
        best = min(
            baselines, key=lambda b: np.mean([_value(r, "equirect", "MRE", k) for r in main[b]])
        )
        for ours_label in (label for label, role in roles.items() if role == "ours"):
            for metric in ("MRE", "delta1"):
                _, sentence = compare(main[ours_label], main[best], "equirect", metric, k)
                lines.append(
                    f"- {k}°, {ours_label} against {best} (the best 2-D row at {k}°): {sentence}"
                )
    return lines + [""]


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


def _ablation_section(
    ablations: dict[str, dict[str, list[dict]]], tilts: list[float]
) -> tuple[list[str], list[str]]:
    """Each group's table (mean ± std over its seeds; MRE under each tilt) and the paired verdicts
    of every row against the group's first."""
    lines, verdicts = ["## Ablations", ""], []
    keys = [f"{t:g}" for t in tilts]
    for group, rows in ablations.items():
        tilted = [
            k for k in keys if all(k in r.get("tilts", {}) for rs in rows.values() for r in rs)
        ]
        extra = ("parameters", "GFLOP / forward", "train step (ms)", *(f"MRE {k}°" for k in tilted))
        lines += [f"### {group}", "", *_table_head("row", extra)]
        for label, rs in rows.items():
            tilt_cells = "".join(
                " | " + _mean_std([_value(r, "equirect", "MRE", k) for r in rs]) for k in tilted
            )
            lines.append(
                f"| {label} | {len(rs)} | {_metric_cells(rs, 'equirect')} | "
                f"{_compute_cells(rs[0])}{tilt_cells} |"
            )
        lines.append("")
        (ref_label, ref), *others = rows.items()
        for label, rs in others:
            for k in ("", *tilted):
                for metric in ("MRE", "delta1"):
                    _, sentence = compare(rs, ref, "equirect", metric, k or None)
                    where = f" at {k}° tilt" if k else ""
                    verdicts.append(f"- {group}: {label} against {ref_label}{where}: {sentence}")
    return lines, verdicts


def write_report(
    study: dict,
    main: dict[str, list[dict]],
    ablations: dict[str, dict[str, list[dict]]],
    out: Path,
    command: str,
    machine: str,
    figures: list[tuple[str, str]],
    pending: list[str] = (),
) -> str:
    """docs/results.md from the stored runs (also returned as text); ``pending`` names the rows
    with runs still missing."""
    roles = {label: study["main"][label].get("role", "reference") for label in main}
    first = next(iter(main.values()))[0]
    data = load_config(Path(study["config_dir"]) / first["config"], first["overrides"]).data
    sizes = " / ".join(
        f"{n} {split}" for n, split in zip(data.synthetic_sizes, ("train", "val", "test"))
    )
    seeds = study["seeds"]
    tilts = study.get("tilts", [])
    every = _unique([*main.values(), *[rs for g in ablations.values() for rs in g.values()]])
    main_lines, verdicts = _main_section(main, roles)
    ablation_lines, ablation_verdicts = _ablation_section(ablations, tilts)
    lines = [
        f"# {study.get('title', 'Results')}",
        "",
        f"Produced by `{command}` on {time.strftime('%Y-%m-%d')} ({machine}). "
        f"Synthetic indoor scenes (`sphgnn.data.SyntheticPanoramas`, {sizes} panoramas at "
        f"{data.height}x{data.width}, a new scene set per seed, shared by every row of that seed), "
        f"the budget `{' '.join(study['budget'])}` for every run, best validation checkpoint, "
        f"test split. Main rows: seeds {', '.join(map(str, seeds))}; ablations: the seeds of "
        f"their group; tables give mean ± standard deviation over seeds. Metrics as the paper's "
        f"Table 5 (equirectangular grid at the ground truth's resolution, "
        f"{data.min_depth:g} < gt <= {data.max_depth:g} m).",
        "",
        f"CPU budget: {sum(r['train_seconds'] for r in every) / 60:.0f} minutes of training in all "
        f"({len(every)} runs; a run shared between tables is trained once"
        + (
            f"; {single} of them in a process of one thread, as `make results` trains them two "
            "side by side: the minutes are each process's wall time"
            if (single := sum(1 for r in every if r.get("threads") == 1))
            else ""
        )
        + "). The raw results of every run are in `docs/results/runs/` (the study's store: a "
        "stored run is not trained again).",
        "",
    ]
    if pending:
        lines += [
            "**Incomplete:** these rows still miss runs (the next `make results` trains them; the "
            "runs column counts what is stored): " + "; ".join(pending) + ".",
            "",
        ]
    lines += [
        *main_lines,
        "",
        *_tilt_section(main, roles, tilts),
        *_interpolation_section(main),
        *_precision_section(main),
        *ablation_lines,
        *_geometry_section(),
        "## What holds here",
        "",
        f"Every verdict is paired by seed: {RULE}.",
        "",
        summary(main, roles, tilts),
        "",
        *claim_lines(
            study.get("claim", {}), main, roles, ablations, tilts, Path(study["config_dir"])
        ),
        *verdicts,
        *ablation_verdicts,
        "",
        "## Figures",
        "",
    ]
    for caption, path in figures:
        lines += [f"![{caption}]({path})", "", f"*{caption}*", ""]
    text = "\n".join(lines) + "\n"
    atomic_write_bytes(out, text.encode())
    return text


def _family(config_dir: Path, result: dict) -> str:
    """``sphere``, ``fusion`` or ``grid``: the kind of model a run trained."""
    name = load_config(config_dir / result["config"], result["overrides"]).model.name
    return {"spheredepth": "sphere", "equirect_unet": "grid"}.get(name, name)


def pareto_front(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The ``(cost, error)`` points that no cheaper (or equally cheap) point beats on error, by
    cost: the frontier curve of one family."""
    front: list[tuple[float, float]] = []
    for cost, error in sorted(points):
        if not front or error < front[-1][1]:
            front.append((cost, error))
    return front


def _rotated(result: dict) -> bool:
    """Whether a run trained with random 3-D rotations: its last ``data.rotation_degrees``
    override is not 0 (the budget pins 0, and runs stored before the default turned to rotations
    trained level unless an override said otherwise)."""
    values = [
        o.split("=", 1)[1] for o in result["overrides"] if o.startswith("data.rotation_degrees=")
    ]
    return bool(values) and float(values[-1]) != 0


def _height(config_dir: Path, result: dict) -> int:
    """The panorama height a run trained at."""
    return load_config(config_dir / result["config"], result["overrides"]).data.height


def make_figures(
    main: dict[str, list[dict]],
    ablations: dict[str, dict[str, list[dict]]],
    out_root: Path,
    fig_dir: Path,
    config_dir: Path,
) -> list[tuple[str, str]]:
    """Training curves, the accuracy against the compute of every row, and (where the first
    seed's checkpoints are at hand) RGB | GT | each main row panels and top-down point-cloud views
    (PNG)."""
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

    every = {
        tuple(r["name"] for r in rs): rs for g in [main, *ablations.values()] for rs in g.values()
    }
    level = [rs for rs in every.values() if not _rotated(rs[0])]
    heights = sorted({_height(config_dir, rs[0]) for rs in level})
    fig, axes = plt.subplots(len(heights), 2, figsize=(11, 3.6 * len(heights)), squeeze=False)
    colours = {"sphere": "C0", "fusion": "C2", "grid": "C3"}
    for row, height in zip(axes, heights):
        points = {(ax_i, family): [] for ax_i in range(2) for family in colours}
        for rs in (rs for rs in level if _height(config_dir, rs[0]) == height):
            mre = [_value(r, "equirect", "MRE") for r in rs]
            x = (_flops(rs[0]) / 1e9, rs[0]["profile"]["train"] * 1e3)
            family = _family(config_dir, rs[0])
            for ax_i, (ax, xv) in enumerate(zip(row, x)):
                points[ax_i, family].append((xv, float(np.mean(mre))))
                ax.errorbar(
                    xv,
                    np.mean(mre),
                    yerr=np.std(mre, ddof=1) if len(mre) > 1 else 0,
                    fmt="o",
                    color=colours[family],
                    capsize=3,
                )
        for (ax_i, family), xy in points.items():  # each family's curve: its Pareto front
            if xy:
                row[ax_i].plot(*zip(*pareto_front(xy)), "-", color=colours[family], alpha=0.6)
        for ax, xlabel in zip(row, ("GFLOP / forward (batch 1)", "training step (ms, batch 4)")):
            ax.set(xlabel=xlabel, ylabel="test MRE (mean ± std)", title=f"{height}x{2 * height}")
            for family, colour in colours.items():
                ax.plot([], [], "o", color=colour, label=family)
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(fig_dir / "frontier.png", dpi=110)
    plt.close(fig)
    figures.append(
        (
            "Test MRE against matrix-product GFLOP and against the measured training step, one "
            "point per level-trained row (sphere, fusion, grid), one pair of plots per resolution; "
            "each family's curve joins its rows that no cheaper row of the family beats",
            "figures/frontier.png",
        )
    )

    firsts = {label: rs[0] for label, rs in main.items()}
    if not all((out_root / r["name"] / "best.pt").is_file() for r in firsts.values()):
        return figures  # the panels need the checkpoints, which only the training machine has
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
    store: Path | None = None,
    train: bool = True,
    reprofile: bool = False,
    write: bool = True,
) -> str:
    """Train (or read back from ``store``) every run of ``config_dir/results.yaml``, seed by seed,
    profile every row, and write ``report`` and its figures. With ``train=False`` nothing is
    trained: the report covers the stored runs and names the missing ones; ``reprofile`` measures
    every row again. With ``write=False`` only the training: no profile (nor the bf16 timing of a
    study with ``bf16: true``) and no report, for several study processes sharing ``out_root``
    and ``store``, each skipping the runs another holds (profile and report once they are done);
    returns what is still missing."""
    study = yaml.safe_load((config_dir / "results.yaml").read_text())
    study["config_dir"] = str(config_dir)
    if seeds is not None:
        study["seeds"] = seeds
    if budget is not None:
        study["budget"] = budget
    roles = [spec.get("role") for spec in study["main"].values()]
    if "ours" not in roles or "baseline" not in roles:
        raise ValueError("configs/results.yaml: main needs a role: ours row and a baseline row")
    _check_claim(study.get("claim", {}), study.get("ablations", {}))
    store = store if store is not None else report.parent / "results" / "runs"
    budget, tilts = list(study["budget"]), list(study.get("tilts", []))

    def one(spec: dict, seed: int) -> dict | None:
        overrides = _overrides(budget, spec)
        name = run_name(config_dir, spec["config"], overrides, seed)
        if not train and not (store / f"{name}.json").is_file():
            return None
        return run(config_dir, out_root, spec["config"], overrides, seed, store, tilts)

    profiled: dict[str, dict] = {}  # a row shared by two tables is measured once

    def with_profiles(specs: dict, found: dict[str, list[dict]]) -> dict[str, list[dict]]:
        if not write:  # timing now would measure beside the other study processes
            return found
        for label, rs in found.items():
            spec = specs[label]
            key = run_name(config_dir, spec["config"], _overrides(budget, spec), 0)
            if key not in profiled:
                profiled[key] = row_profile(
                    config_dir, spec["config"], _overrides(budget, spec), store, reprofile
                )
            for r in rs:
                r["profile"] = profiled[key]
        return found

    def rows(specs: dict, group_seeds: list[int]) -> dict[str, list[dict]]:
        found = {label: {} for label in specs}
        for seed in group_seeds:  # seed by seed: a partial study already pairs
            for label, spec in specs.items():
                found[label][seed] = one(spec, seed)
        for label, by_seed in found.items():
            missing = [s for s, r in by_seed.items() if r is None]
            if missing:
                pending.append(f"{label} (seeds {', '.join(map(str, missing))})")
        return {
            label: [r for r in by_seed.values() if r is not None]
            for label, by_seed in found.items()
            if any(r is not None for r in by_seed.values())
        }

    pending: list[str] = []
    main = with_profiles(study["main"], rows(study["main"], study["seeds"]))
    if write and study.get("bf16", False):  # sphere models: also evaluated and timed in bf16
        main = {
            label: [add_precisions(out_root, r, store) if r["interpolations"] else r for r in rs]
            for label, rs in main.items()
        }
    ablations = {
        group: with_profiles(specs, found)
        for group, (specs, group_seeds) in _groups(study).items()
        if (found := rows(specs, group_seeds))
    }
    if not write:
        return "missing: " + "; ".join(pending) if pending else "every run is stored"
    if not main:
        raise ValueError(f"no run of the study is stored in {store}: run it without --report-only")
    figures = make_figures(main, ablations, out_root, report.parent / "figures", config_dir)
    return write_report(study, main, ablations, report, command, machine, figures, pending)


__all__ = [
    "NAME_REFERENCE",
    "claim_lines",
    "compare",
    "pareto_front",
    "row_profile",
    "run",
    "run_config",
    "run_name",
    "run_study",
    "study_row_config",
    "study_run_names",
    "summary",
    "write_report",
]
