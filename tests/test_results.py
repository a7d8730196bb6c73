"""The results study end to end on a tiny budget (a smoke test of scripts/results.py)."""

import json
import shutil

import pytest

from sphgnn.runtime import load_config
from studies.results import (
    NAME_REFERENCE,
    _rotated,
    claim_lines,
    compare,
    pareto_front,
    run_name,
    run_study,
    study_run_names,
    summary,
)


def test_run_names_follow_the_whole_resolved_config(root, tmp_path):
    configs = root / "configs"
    name = run_name(configs, "synthetic.yaml", ["train.lr=1e-3", "train.epochs=3"], 0)
    assert name == run_name(configs, "synthetic.yaml", ["train.epochs=3", "train.lr=1e-3"], 0)
    assert run_name(configs, "synthetic.yaml", [], 0) != run_name(configs, "synthetic.yaml", [], 1)
    assert run_name(configs, "synthetic.yaml", [], 0) != run_name(
        configs, "synthetic.yaml", ["model.width=0.5"], 0
    )
    # where a run goes is not what it is
    assert run_name(configs, "synthetic.yaml", ["output.name=x"], 0) == run_name(
        configs, "synthetic.yaml", [], 0
    )
    # the same run spelt two ways is one run; an edited config file is a new one
    assert run_name(configs, "synthetic.yaml", ["model.width=0.3"], 0) == run_name(
        configs, "synthetic.yaml", [], 0
    )
    edited = tmp_path / "synthetic.yaml"
    edited.write_text((configs / "synthetic.yaml").read_text().replace("width: 0.3", "width: 0.4"))
    assert run_name(tmp_path, "synthetic.yaml", [], 0) != run_name(configs, "synthetic.yaml", [], 0)


def test_a_changed_default_renames_no_stored_run(root):
    # the default trains with rotations now: names are drawn against the defaults as
    # NAME_REFERENCE keeps them, so the study's level runs (its budget pins the old value) keep
    # the names they were stored under, and every stored run is still one of the study's
    configs = root / "configs"
    old = NAME_REFERENCE["data"]["rotation_degrees"]
    assert load_config(configs / "synthetic.yaml").data.rotation_degrees != old
    level = run_name(configs, "synthetic.yaml", [f"data.rotation_degrees={old}"], 0)
    assert level != run_name(configs, "synthetic.yaml", [], 0)
    assert run_name(configs, "synthetic.yaml", [], 0) == run_name(
        configs, "synthetic.yaml", ["data.rotation_degrees=20"], 0
    )
    names = study_run_names(configs)
    stored = {p.stem for p in (root / "docs" / "results" / "runs").glob("*.json")}
    assert stored and stored <= set(names)
    assert names["synthetic_bf21a9e8_seed0"][0] == "main"  # the level sphere row, stored first


def _runs(values, metric="MRE"):
    return [
        {
            "seed": s,
            "evaluation": {"methods": {"m": {"equirect": {metric: v}, "seam": {"ratio": v}}}},
        }
        for s, v in enumerate(values)
    ]


def test_compare_pairs_runs_by_seed():
    verdict, text = compare(_runs([0.10, 0.11, 0.12]), _runs([0.20, 0.21, 0.22]), "equirect", "MRE")
    assert verdict == "wins" and "**wins**" in text
    # a seed that is hard for both rows: unpaired the spread hides it, paired ours wins every seed
    verdict, _ = compare(_runs([0.10, 0.30, 0.20]), _runs([0.11, 0.31, 0.21]), "equirect", "MRE")
    assert verdict == "wins"
    verdict, _ = compare(_runs([0.10, 0.15, 0.20]), _runs([0.16, 0.10, 0.18]), "equirect", "MRE")
    assert verdict == "tie"
    verdict, _ = compare(
        _runs([0.9, 0.91, 0.92], "delta1"), _runs([0.8, 0.81, 0.82], "delta1"), "equirect", "delta1"
    )
    assert verdict == "wins"  # higher is better for delta1
    verdict, _ = compare(_runs([2.0, 2.1, 2.2]), _runs([1.0, 1.1, 1.2]), "seam", "ratio")
    assert verdict == "loses"  # a lower jump ratio is better


def _full_runs(mre, delta1, seam, tilted):
    def method(m, d, r):
        return {
            "equirect": {"MRE": m, "delta1": d},
            "polar": {"MRE": m, "delta1": d},
            "seam": {"ratio": r},
        }

    return [
        {
            "seed": s,
            "evaluation": {"methods": {"m": method(m, d, r)}},
            "tilts": {"10": method(t, d, r)},
            "profile": {"forward_flops": 3e8, "batch": 1},
        }
        for s, (m, d, r, t) in enumerate(zip(mre, delta1, seam, tilted))
    ]


def test_the_summary_says_where_ours_wins_ties_and_loses_against_the_best_baseline():
    main = {
        "ours": _full_runs(
            [0.09, 0.10, 0.11], [0.95, 0.90, 0.93], [1.0, 1.0, 1.0], [0.2, 0.3, 0.1]
        ),
        "weak 2-D": _full_runs(
            [0.20, 0.21, 0.22], [0.5, 0.5, 0.5], [9.0, 9.0, 9.0], [0.4, 0.4, 0.4]
        ),
        "best 2-D": _full_runs(
            [0.10, 0.11, 0.12], [0.95, 0.91, 0.92], [0.5, 0.6, 0.7], [0.2, 0.3, 0.1]
        ),
    }
    roles = {"ours": "ours", "weak 2-D": "baseline", "best 2-D": "baseline"}
    text = summary(main, roles, [10])
    assert "Against the best 2-D baseline, best 2-D" in text
    assert "wins MRE (overall), MRE (polar caps)" in text  # better by 0.01 on every seed
    assert "ties delta1 (overall), delta1 (polar caps), MRE at 10° tilt" in text
    assert "loses seam jump ratio" in text
    assert "paired improvement +0.0100 ± 0.0000" in text and "1.00x the FLOPs" in text


def test_the_claim_pits_each_groups_sphere_rows_against_its_best_2d_row(root):
    def rows(config, mre, delta1):
        runs = _full_runs(mre, delta1, [1.0] * 3, mre)
        return [{**r, "config": config, "overrides": []} for r in runs]

    group = {
        "weak grid": rows("synthetic_equirect.yaml", [0.30, 0.31, 0.32], [0.6] * 3),
        "sphere": rows("synthetic.yaml", [0.10, 0.11, 0.12], [0.95, 0.93, 0.94]),
        "best grid": rows("synthetic_equirect.yaml", [0.12, 0.13, 0.14], [0.90, 0.88, 0.89]),
        "fusion": rows("synthetic_fusion.yaml", [0.14, 0.15, 0.16], [0.80, 0.79, 0.81]),
    }
    main = {
        "level sphere": group["sphere"],
        "level grid": rows("synthetic_equirect.yaml", [0.05, 0.06, 0.07], [0.99] * 3),
    }
    roles = {"level sphere": "ours", "level grid": "baseline"}
    claim = {"groups": ["G", "not trained yet"], "default": {"group": "G", "row": "sphere"}}
    lines = claim_lines(claim, main, roles, {"G": group}, [10], root / "configs")
    assert lines[0] == "**Beyond the main table.**" and len(lines) == 5  # head, 2 lines, blanks
    # the group's best 2-D row by mean MRE, not the sphere row (lower still) nor the weak grid
    assert lines[2].startswith("- G: against its best 2-D row, best grid: sphere (")
    assert (
        "sphere (1.00x the FLOPs), paired over 3 seeds: wins MRE (overall), delta1 (overall)"
        in (lines[2])
    )
    assert "fusion (1.00x the FLOPs), paired over 3 seeds: loses MRE (overall), delta1" in lines[2]
    assert "weak grid (" not in lines[2] and "MRE (polar caps)" not in lines[2]
    # the default against the main table's best baseline, on every measure
    assert lines[3].startswith("- The default, sphere, against the main table's best 2-D baseline")
    assert "loses MRE (overall), delta1 (overall)" in lines[3] and "polar caps" in lines[3]
    with pytest.raises(ValueError, match="claim group 'G' needs 2-D and other rows"):
        claim_lines(
            {"groups": ["G"]}, main, roles, {"G": {"g": group["best grid"]}}, [], root / "configs"
        )
    assert claim_lines({}, main, roles, {"G": group}, [10], root / "configs") == []
    claim["next"] = ["A wider kernel."]
    lines = claim_lines(claim, main, roles, {"G": group}, [10], root / "configs")
    assert lines[-4:] == ["**Not tried yet.**", "", "- A wider kernel.", ""]


def test_the_frontier_curve_keeps_the_rows_no_cheaper_row_beats():
    points = [(3.0, 0.20), (1.0, 0.30), (2.0, 0.35), (2.0, 0.25), (4.0, 0.22), (5.0, 0.10)]
    assert pareto_front(points) == [(1.0, 0.30), (2.0, 0.25), (3.0, 0.20), (5.0, 0.10)]
    assert pareto_front([]) == []


def test_rotation_is_read_from_a_runs_last_override():
    assert not _rotated({"overrides": ["train.epochs=12"]})  # stored before the default moved
    assert not _rotated({"overrides": ["train.epochs=12", "data.rotation_degrees=0"]})
    assert _rotated({"overrides": ["data.rotation_degrees=0", "data.rotation_degrees=20"]})
    assert not _rotated({"overrides": ["data.rotation_degrees=20", "data.rotation_degrees=0.0"]})


TINY_STUDY = """
budget: [train.epochs=1, "data.synthetic_sizes=[4,2,2]"]
seeds: [0, 1]
tilts: [10]
main:
  "sphere": {config: synthetic.yaml, role: ours}
  "grid": {config: synthetic_equirect.yaml, set: [model.padding=circular], role: baseline}
ablations:
  "A group":
    seeds: [0, 1]
    set: [model.labelling=canonical]
    rows:
      "canonical": {config: synthetic.yaml}
      "canonical again": {config: synthetic.yaml, set: [model.labelling=canonical]}
"""


def test_a_claim_naming_no_group_of_the_study_is_refused(tmp_path, root):
    configs = tmp_path / "configs"
    shutil.copytree(root / "configs", configs)
    study = TINY_STUDY + 'claim: {groups: ["A group", "A grup"]}\n'
    (configs / "results.yaml").write_text(study)
    with pytest.raises(ValueError, match="claim names the group 'A grup', which is not one of"):
        run_study(configs, tmp_path / "runs", tmp_path / "r.md", "t", "m", train=False)
    bad_row = TINY_STUDY + 'claim: {default: {group: "A group", row: "nope"}}\n'
    (configs / "results.yaml").write_text(bad_row)
    with pytest.raises(ValueError, match="claim.default names the row 'nope'"):
        run_study(configs, tmp_path / "runs", tmp_path / "r.md", "t", "m", train=False)


@pytest.mark.slow
def test_tiny_study_writes_the_report_and_its_figures(tmp_path, root):
    configs = tmp_path / "configs"
    shutil.copytree(root / "configs", configs)
    (configs / "results.yaml").write_text(TINY_STUDY)
    report, store = tmp_path / "docs" / "results.md", tmp_path / "store"

    def study(**kw):
        return run_study(
            configs, tmp_path / "runs", report, "test", "this machine", store=store, **kw
        )

    text = study()
    assert report.read_text() == text
    for section in (
        "## The sphere against the 2-D baselines",
        "### Polar caps",
        "### Seam",
        "### A tilted camera",
        "### Output interpolation",
        "### A group",
        "## What holds here",
    ):
        assert section in text
    assert "Incomplete" not in text
    assert text.count("- Against ") == 1  # each ours row against each baseline
    assert "paired improvement" in text and "better on" in text
    assert "MRE 10°" in text
    for figure in ("training_curves.png", "frontier.png", "panels.png", "point_clouds.png"):
        assert (report.parent / "figures" / figure).stat().st_size > 1000
        assert f"figures/{figure}" in text
    # 2 main rows x 2 seeds, the canonical row x 2 seeds (the group's set; "canonical again" is
    # the same run)
    stored = sorted(store.glob("*.json"))
    assert len(stored) == 6
    result = json.loads(stored[0].read_text())
    assert set(result["tilts"]) == {"10"} and result["evaluation"]["tilt"]["degrees"] == 0
    again = study()
    assert again == text  # finished runs are read back, not trained again
    # from the store alone, with a run missing: nothing is trained and the report says so
    shutil.rmtree(tmp_path / "runs")
    canonical = next(
        p for p in stored if json.loads(p.read_text())["overrides"][-1].endswith("canonical")
    )
    canonical.unlink()
    partial = study(train=False)
    assert "**Incomplete:**" in partial and "canonical (seeds " in partial
    assert not (tmp_path / "runs").exists()
    # a run another study process holds is skipped; --train-only writes no report and times
    # nothing, not even a bf16 study's precisions
    from sphgnn.training.lock import RunLock

    (configs / "results.yaml").write_text(TINY_STUDY + "bf16: true\n")

    name = canonical.stem
    claim = RunLock(tmp_path / "runs" / ".claims" / name)
    claim.acquire()
    report.unlink()
    assert study(write=False).startswith("missing: canonical (seeds ")
    assert not canonical.exists() and not (tmp_path / "runs" / name).exists()
    claim.release()
    assert study(write=False) == "every run is stored"
    assert json.loads(canonical.read_text())["threads"] >= 1
    assert not any("precisions" in json.loads(p.read_text()) for p in store.glob("*.json"))
    assert not report.exists()  # no report written


def test_a_study_row_resolves_to_its_budget_group_and_row_overrides():
    from pathlib import Path

    from studies.results import study_row_config

    configs = Path(__file__).resolve().parents[1] / "configs"
    row = study_row_config(
        configs, "Frontier at 128x256, about 0.33 GFLOP", "SphereDepth {4,2} (width 0.29)"
    )
    assert (row.model.mr, row.model.tr, row.model.width) == (4, 2, 0.29)  # the row's own
    assert (row.data.height, row.data.width, row.train.epochs) == (128, 256, 10)  # the group's
    with pytest.raises(ValueError, match="has no row 'nope'"):
        study_row_config(configs, "Frontier at 128x256, about 0.33 GFLOP", "nope")
