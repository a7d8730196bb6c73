"""The peers' evaluation protocols on hand-made images, each against its answer worked out by hand,
and the masked-pixel bias that is no protocol."""

import numpy as np
import pytest

from sphgnn.metrics import depth_metrics
from sphgnn.protocols import PROTOCOLS, check_protocols, protocol_metrics

# six pixels: invalid (0), below 0.1 m, two ordinary, one between 10 and 16 m, one beyond 16 m
GT = np.array([0.0, 0.05, 2.0, 4.0, 12.0, 20.0])
PRED = np.array([1.0, 0.3, 2.5, 3.0, 11.0, 9.0])


def mre(pred, gt):
    return float(np.mean(np.abs(gt - pred) / gt))


def test_spheredepth_counts_0_1_to_the_runs_cap_and_is_the_default_metric():
    got = protocol_metrics(PRED, GT, PROTOCOLS["spheredepth"], max_depth=16.0)
    # counted: 2, 4, 12 (0.05 is below the floor, 20 beyond 16 m)
    assert got["MRE"] == pytest.approx(mre(np.array([2.5, 3.0, 11.0]), np.array([2.0, 4.0, 12.0])))
    assert got == depth_metrics(PRED, GT, max_depth=16.0)  # the same numbers as the default
    on_3d60 = protocol_metrics(PRED, GT, PROTOCOLS["spheredepth"], max_depth=10.0)
    assert on_3d60["MRE"] == pytest.approx(mre(np.array([2.5, 3.0]), np.array([2.0, 4.0])))


def test_unifuse_masks_beyond_10_m_and_clamps_both_to_0_1_and_10():
    got = protocol_metrics(PRED, GT, PROTOCOLS["unifuse"], max_depth=16.0)
    # counted: 0 < gt <= 10 -> 0.05, 2, 4; gt 0.05 clamped to 0.1; predictions in [0.1, 10]
    gt, pred = np.array([0.1, 2.0, 4.0]), np.array([0.3, 2.5, 3.0])
    assert got["MRE"] == pytest.approx(mre(pred, gt))
    # ratios 3, 1.25 and 4 / 3: none below 1.25, the last two below 1.25^2
    assert got["delta1"] == 0.0 and got["delta2"] == pytest.approx(2 / 3)
    # a prediction beyond 10 m is clamped to 10 (UniFuse clamps the ground truth there instead)
    far = protocol_metrics(np.array([15.0]), np.array([8.0]), PROTOCOLS["unifuse"], 16.0)
    assert far["MAE"] == pytest.approx(2.0)


def test_hohonet_counts_every_positive_depth_clipped_to_0_01_and_10():
    got = protocol_metrics(PRED, GT, PROTOCOLS["hohonet"], max_depth=16.0)
    gt = np.array([0.05, 2.0, 4.0, 10.0, 10.0])  # 12 and 20 m count, as 10 m
    pred = np.array([0.3, 2.5, 3.0, 10.0, 9.0])
    assert got["MRE"] == pytest.approx(mre(pred, gt))
    assert got["MAE"] == pytest.approx(np.mean(np.abs(gt - pred)))


def test_median_alignment_removes_any_global_scale():
    gt = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    for scale in (0.1, 3.0):
        got = protocol_metrics(gt * scale, gt, PROTOCOLS["median"], max_depth=16.0)
        assert got["MRE"] == pytest.approx(0.0, abs=1e-12) and got["delta1"] == 1.0
    plain = protocol_metrics(gt * 3.0, gt, PROTOCOLS["spheredepth"], max_depth=16.0)
    assert plain["MRE"] > 1.0  # unaligned: the scale is an error


def test_the_sphere_protocol_weights_each_sample_by_its_solid_angle():
    gt, pred = np.array([1.0, 1.0]), np.array([1.5, 1.0])
    equal = protocol_metrics(pred, gt, PROTOCOLS["sphere"], 16.0)
    weighted = protocol_metrics(pred, gt, PROTOCOLS["sphere"], 16.0, weights=np.array([3.0, 1.0]))
    assert equal["MRE"] == pytest.approx(0.25) and weighted["MRE"] == pytest.approx(0.375)


def test_the_masked_pixel_bias_is_no_protocol_it_inflates_delta1():
    gt = np.array([0.0, 0.0, 0.0, 2.0])  # three invalid pixels, one valid
    pred = np.array([5.0, 5.0, 5.0, 4.0])  # the valid one is off by a factor of 2
    honest = protocol_metrics(pred, gt, PROTOCOLS["spheredepth"], 16.0)
    assert honest["delta1"] == 0.0
    # PanoFormer's code multiplies both by the mask, so the invalid pixels compare 0 with 0
    mask = gt > 0
    masked_pred, masked_gt = pred * mask, gt * mask
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.maximum(masked_gt / masked_pred, masked_pred / masked_gt)
    biased = float(np.mean(np.where(np.isnan(ratio), 1.0, ratio) < 1.25))  # 0 / 0 counts as 1
    assert biased == 0.75 > honest["delta1"]


def test_protocol_names_are_checked():
    assert check_protocols(["unifuse", "spheredepth", "unifuse"]) == ["unifuse", "spheredepth"]
    with pytest.raises(ValueError, match="protocol must be one or more of spheredepth"):
        check_protocols(["bifuse"])
    with pytest.raises(ValueError, match="got none"):
        check_protocols([])


def test_evaluate_writes_one_table_per_protocol(checkpoint, tmp_path, capsys):
    import json

    from sphgnn.cli.evaluate import main as evaluate_main

    out = tmp_path / "eval"
    args = ["--checkpoint", str(checkpoint), "--out", str(out), "--baseline"]
    assert evaluate_main([*args, "--protocol", "unifuse,spheredepth,median"]) == 0
    printed = capsys.readouterr().out
    assert [
        line.split(":")[0] for line in printed.splitlines() if line.startswith("Protocol ")
    ] == [
        "Protocol unifuse",
        "Protocol spheredepth",
        "Protocol median",
    ]
    saved = json.loads((out / "metrics.json").read_text())
    assert list(saved["protocols"]) == ["unifuse", "spheredepth", "median"]
    assert "UniFuse/metrics.py" in saved["protocols"]["unifuse"]
    for method in ("SphereDepth", "constant median"):
        tables = saved["methods"][method]["protocols"]
        assert set(tables) == {"unifuse", "spheredepth", "median"}
        # the run's range is the protocol's (0.1 .. 16 m): the default table is spheredepth's
        assert tables["spheredepth"] == pytest.approx(saved["methods"][method]["equirect"])
        assert tables["median"]["MRE"] != pytest.approx(tables["spheredepth"]["MRE"])
    assert "SphereDepth,protocol=median," in (out / "metrics.csv").read_text()
    with pytest.raises(SystemExit):
        evaluate_main([*args, "--protocol", "panoformer"])
    assert "--protocol: protocol must be one or more of" in capsys.readouterr().err
