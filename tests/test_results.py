"""The results study end to end on a tiny budget (a smoke test of scripts/results.py)."""

import pytest

from studies.results import compare, run_name, run_study


def test_run_names_follow_the_whole_resolved_config(root, tmp_path):
    configs = root / "configs"
    name = run_name(configs, "synthetic.yaml", ["train.lr=1e-3", "train.epochs=3"], 0)
    assert name == run_name(configs, "synthetic.yaml", ["train.epochs=3", "train.lr=1e-3"], 0)
    assert run_name(configs, "synthetic.yaml", [], 0) != run_name(configs, "synthetic.yaml", [], 1)
    assert run_name(configs, "synthetic.yaml", [], 0) != run_name(
        configs, "synthetic.yaml", ["model.width=0.5"], 0
    )
    # the same run spelt two ways is one run; an edited config file is a new one
    assert run_name(configs, "synthetic.yaml", ["model.width=0.3"], 0) == run_name(
        configs, "synthetic.yaml", [], 0
    )
    edited = tmp_path / "synthetic.yaml"
    edited.write_text((configs / "synthetic.yaml").read_text().replace("width: 0.3", "width: 0.4"))
    assert run_name(tmp_path, "synthetic.yaml", [], 0) != run_name(configs, "synthetic.yaml", [], 0)


def _runs(values, metric="MRE"):
    return [
        {"evaluation": {"methods": {"m": {"equirect": {metric: v}, "seam": {"ratio": v}}}}}
        for v in values
    ]


def test_compare_needs_a_margin_beyond_the_seed_spread():
    wins, text = compare(_runs([0.10, 0.11, 0.12]), _runs([0.20, 0.21, 0.22]), "equirect", "MRE")
    assert wins and "wins" in text
    wins, text = compare(_runs([0.10, 0.15, 0.20]), _runs([0.16, 0.17, 0.18]), "equirect", "MRE")
    assert not wins and "within the spread" in text  # ahead on the mean, inside the spread
    wins, _ = compare(
        _runs([0.9, 0.91, 0.92], "delta1"), _runs([0.8, 0.81, 0.82], "delta1"), "equirect", "delta1"
    )
    assert wins  # higher is better for delta1
    wins, text = compare(_runs([2.0, 2.1, 2.2]), _runs([1.0, 1.1, 1.2]), "seam", "ratio")
    assert not wins and "loses" in text  # a lower jump ratio is better


@pytest.mark.slow
def test_tiny_study_writes_the_report_and_its_figures(tmp_path, root):
    budget = ["train.epochs=1", "data.synthetic_sizes=[4,2,2]"]
    report = tmp_path / "docs" / "results.md"

    def study():
        return run_study(
            root / "configs",
            tmp_path / "runs",
            report,
            "test",
            "this machine",
            seeds=[0, 1],
            budget=budget,
        )

    text = study()
    assert report.read_text() == text
    for section in (
        "## The sphere against the 2-D baselines",
        "### Polar caps",
        "### Seam",
        "### Output interpolation",
        "### Kernel x slot labelling",
        "## What holds here",
    ):
        assert section in text
    assert text.count("- Against ") == 3  # one verdict per 2-D baseline
    for figure in ("training_curves.png", "panels.png", "point_clouds.png"):
        assert (report.parent / "figures" / figure).stat().st_size > 1000
        assert f"figures/{figure}" in text
    runs = sorted(p.name for p in (tmp_path / "runs").iterdir())
    # main rows x seeds, then the ablations that no other row already trains
    assert len(runs) == 5 * 2 + 7 + 1 + 1
    again = study()
    assert again == text  # finished runs are read back, not retrained
