"""Losses and metrics on hand-computed cases."""

import math

import numpy as np
import pytest
import torch

from sphgnn.losses import depth_loss, multi_scale_loss
from sphgnn.metrics import METRICS, MetricAverager, depth_metrics


def test_log_loss_is_the_mean_over_valid_entries_and_ignores_invalid_ones():
    pred = torch.tensor([1.0, 2.0, 4.0, 0.0], requires_grad=True)
    gt = torch.tensor([2.0, 2.0, 1.0, 0.0])  # last entry: invalid (and zero: no log taken)
    mask = torch.tensor([True, True, True, False])
    loss = depth_loss(pred, gt, mask, "log")
    assert loss.item() == pytest.approx((math.log(2) + 0 + math.log(4)) / 3)
    loss.backward()
    assert torch.isfinite(pred.grad).all() and pred.grad[3] == 0


def test_abs_and_berhu():
    pred, gt, mask = (
        torch.tensor([1.0, 3.0, 0.5]),
        torch.tensor([2.0, 2.0, 2.5]),
        torch.ones(3, dtype=torch.bool),
    )
    assert depth_loss(pred, gt, mask, "abs").item() == pytest.approx((1 + 1 + 2) / 3)
    # c = 0.2 * max|e| = 0.4: every error is above c -> (e^2 + c^2) / 2c
    expect = np.mean([(e * e + 0.16) / 0.8 for e in (1.0, 1.0, 2.0)])
    assert depth_loss(pred, gt, mask, "berhu").item() == pytest.approx(expect)
    small = depth_loss(
        torch.tensor([1.0, 1.95]),
        torch.tensor([2.0, 2.0]),
        torch.ones(2, dtype=torch.bool),
        "berhu",
    )
    assert small.item() == pytest.approx(((1 + 0.04) / 0.4 + 0.05) / 2)  # 0.05 < c = 0.2: stays L1


def test_multi_scale_weights_and_empty_stages():
    p = [torch.full((2, 4), 2.0), torch.full((2, 1), 1.0)]
    t = [torch.full((2, 4), 1.0), torch.full((2, 1), 1.0)]
    m = [torch.ones(2, 4, dtype=torch.bool), torch.zeros(2, 1, dtype=torch.bool)]
    assert multi_scale_loss(p, t, m, [0.5, 1.0]).item() == pytest.approx(0.5 * math.log(2))
    with pytest.raises(ValueError, match="one weight per stage"):
        multi_scale_loss(p, t, m, [1.0])
    with pytest.raises(ValueError, match="loss kind must be one of"):
        depth_loss(p[0], t[0], m[0], "l2")


def test_metrics_hand_computed():
    gt = np.array([1.0, 2.0, 4.0, 0.05, 20.0, 0.0])  # the last three are outside (0.1, 10]
    pred = np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0])
    m = depth_metrics(pred, gt, max_depth=10)
    assert m["MAE"] == pytest.approx((1 + 0 + 2) / 3)
    assert m["MRE"] == pytest.approx((1 / 1 + 0 + 2 / 4) / 3)
    assert m["RMSE"] == pytest.approx(math.sqrt((1 + 0 + 4) / 3))
    assert m["RMSE_log"] == pytest.approx(math.sqrt((math.log10(2) ** 2 * 2) / 3))  # log10, not ln
    assert m["delta1"] == pytest.approx(1 / 3) and m["delta3"] == pytest.approx(
        1 / 3
    )  # ratio 2 > 1.25^3
    assert list(m) == list(METRICS)


def test_prediction_is_clamped_and_median_scaling_is_opt_in():
    gt = np.array([1.0, 2.0])
    assert depth_metrics(np.array([0.0, 50.0]), gt, max_depth=10)["MAE"] == pytest.approx(
        (0.9 + 8) / 2
    )
    scaled = depth_metrics(np.array([2.0, 4.0]), gt, max_depth=10, median_scaling=True)
    assert scaled["MAE"] == pytest.approx(0.0) and scaled["delta1"] == 1.0
    assert depth_metrics(np.array([2.0, 4.0]), gt, max_depth=10)["MAE"] == pytest.approx(1.5)


def test_area_weights_and_per_image_mean():
    gt, pred = np.array([1.0, 1.0]), np.array([1.0, 2.0])
    assert depth_metrics(pred, gt, 10, weights=np.array([3.0, 1.0]))["MAE"] == pytest.approx(0.25)
    avg = MetricAverager()
    avg.add(depth_metrics(np.array([2.0]), np.array([1.0]), 10))  # MAE 1, one pixel
    avg.add(depth_metrics(np.full(9, 1.0), np.full(9, 1.0), 10))  # MAE 0, nine pixels
    avg.add(
        depth_metrics(np.array([1.0]), np.array([0.0]), 10)
    )  # no valid pixel: skipped, not a zero
    assert avg.result()["MAE"] == pytest.approx(0.5) and avg.skipped == 1 and avg.count == 2


@pytest.mark.parametrize("kind", ["log", "abs", "berhu"])
def test_invalid_entries_change_nothing_and_nothing_waits_for_the_device(kind):
    import torch._dynamo as dynamo

    pred, gt = torch.tensor([1.0, 3.0, 0.5]), torch.tensor([2.0, 2.0, 2.5])
    mask = torch.ones(3, dtype=torch.bool)
    ref = depth_loss(pred, gt, mask, kind)
    # an invalid entry with a huge error (a masked max must not see it) or a zero target
    for extra_pred, extra_gt, valid in ((100.0, 0.01, False), (5.0, 0.0, True)):
        p = torch.cat([pred, torch.tensor([extra_pred])]).requires_grad_()
        loss = depth_loss(
            p,
            torch.cat([gt, torch.tensor([extra_gt])]),
            torch.cat([mask, torch.tensor([valid])]),
            kind,
        )
        torch.testing.assert_close(loss, ref)
        loss.backward()
        assert p.grad[3] == 0 and torch.isfinite(p.grad).all()
    # no boolean indexing or branch on values: the loss traces as one graph (no host sync)
    dynamo.reset()
    explained = dynamo.explain(
        lambda t: depth_loss(t, gt, torch.tensor([True, False, True]), kind)
    )(pred)
    assert explained.graph_break_count == 0
