"""The results study end to end on a tiny budget (a smoke test of scripts/results.py)."""
import pytest

from sphgnn.results import run_name, run_study

from test_training import ROOT


def test_run_names_are_stable_and_distinct():
    assert run_name("synthetic.yaml", ["b=1", "a=2"], 0) == run_name("synthetic.yaml", ["a=2", "b=1"], 0)
    assert run_name("synthetic.yaml", [], 0) != run_name("synthetic.yaml", [], 1)
    assert run_name("synthetic.yaml", [], 0) != run_name("synthetic.yaml", ["model.tr=1"], 0)


@pytest.mark.slow
def test_tiny_study_writes_the_report_and_its_figures(tmp_path):
    budget = ["train.epochs=1", "data.synthetic_sizes=[4,2,2]", "data.height=32", "data.width=64"]
    report = tmp_path / "docs" / "results.md"
    text = run_study(ROOT / "configs", tmp_path / "runs", report, "test", "this machine", seeds=[0], budget=budget)
    assert report.read_text() == text
    for section in ("## SphereDepth vs an equirectangular UNet", "### Polar regions", "### Kernel", "### Slot labelling",
                    "### Loss", "### Mesh and triangle resolution", "## What holds here"):
        assert section in text
    for figure in ("training_curves.png", "panels.png", "point_clouds.png"):
        assert (report.parent / "figures" / figure).stat().st_size > 1000
        assert f"figures/{figure}" in text
    runs = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert len(runs) == 8  # shared runs (the default config) are trained once
    again = run_study(ROOT / "configs", tmp_path / "runs", report, "test", "this machine", seeds=[0], budget=budget)
    assert again == text  # finished runs are read back, not retrained
