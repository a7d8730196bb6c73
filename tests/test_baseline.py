"""The equirectangular baseline, its domain, and the polar / seam measures."""

import numpy as np
import pytest
import torch

from sphgnn.metrics import latitude_band, seam_jumps
from sphgnn.models import EquirectUNet, SphereDepthUNet
from sphgnn.runtime import load_config
from sphgnn.runtime.domains import EquirectDomain
from sphgnn.runtime.evaluation import evaluate_checkpoint
from sphgnn.training import Trainer


def params(model):
    return sum(p.numel() for p in model.parameters())


def test_shapes_and_a_parameter_count_like_the_sphere_model():
    net = EquirectUNet(width=0.25, num_pools=3)
    out = net(torch.rand(2, 3, 64, 128))
    assert [tuple(o.shape) for o in out] == [(2, 1, 64 // 2**s, 128 // 2**s) for s in range(3)]
    assert all((o > 0).all() for o in out) and net.output_stages == [0, 1, 2]
    sphere = SphereDepthUNet(3, 2, width=0.25, num_pools=3)
    ratio = params(EquirectUNet(width=0.25 * 2 / 3, num_pools=3)) / params(sphere)
    assert 0.8 < ratio < 1.25
    with pytest.raises(ValueError, match="divisible by 8"):
        net(torch.rand(1, 3, 60, 120))


def test_equirect_targets_are_masked_block_means():
    domain = EquirectDomain(
        EquirectUNet(width=0.125, num_pools=2).output_stages, 2, 1, max_depth=16
    )
    gt = torch.zeros(1, 8, 16)
    gt[0, :2, :2] = torch.tensor([[1.0, 3.0], [0.0, 20.0]])  # 0 invalid, 20 beyond max depth
    gt[0, 2, 2] = 0.05  # below min_depth
    targets, masks = domain.targets({"gt": gt}, torch.device("cpu"))
    assert targets[0].shape == (1, 1, 8, 16) and targets[1].shape == (1, 1, 4, 8)
    assert targets[1][0, 0, 0, 0] == 2.0 and masks[1][0, 0, 0, 0]  # mean of the two valid pixels
    assert not masks[1][0, 0, 1, 1] and targets[1][0, 0, 1, 1] == 0
    assert not masks[0][0, 0, 2, 2]
    # the valid range is the domain's (config data.min_depth / max_depth), not a literal
    wide = EquirectDomain([0, 1], 2, 1, min_depth=0.01, max_depth=32)
    targets, masks = wide.targets({"gt": gt}, torch.device("cpu"))
    assert masks[0][0, 0, 2, 2] and targets[1][0, 0, 0, 0] == 8.0  # (1 + 3 + 20) / 3


def test_polar_band_and_seam_jumps():
    band = latitude_band(6, 12, 60.0)  # row centres at +-75, +-45, +-15 degrees
    assert band[:, 0].tolist() == [True, False, False, False, False, True]
    gt = np.ones((4, 8))
    gt[:, -1] = 2.0
    gt[3, 0] = 0.0  # an invalid pixel drops its row
    pred = np.ones((4, 8))
    assert seam_jumps(pred, gt) == (0.0, 1.0)
    assert seam_jumps(pred, np.zeros((4, 8))) is None


def test_baseline_trains_and_evaluates_through_the_same_loop(tmp_path, tiny_config, root):
    config = tiny_config(tmp_path, "model.name=equirect_unet", "model.width=0.1", "train.epochs=1")
    Trainer(config).fit()
    results = evaluate_checkpoint(
        tmp_path / "run" / "best.pt", "test", out_dir=tmp_path / "eval", baseline=True
    )
    r = results["methods"]["equirect_unet"]
    assert r["images"] == 2 and {"equirect", "sphere", "polar", "seam"} <= set(r)
    assert r["seam"]["gt_jump"] >= 0 and np.isfinite(r["sphere"]["MAE"])
    assert load_config(root / "configs" / "synthetic_equirect.yaml").model.name == "equirect_unet"


@pytest.mark.parametrize("pack", [1, 2])
def test_circular_padding_makes_the_unet_equivariant_to_yaw(pack):
    torch.manual_seed(0)
    x = torch.rand(1, 3, 32, 64)
    shift = pack * 2**2  # a roll by whole coarsest-level cells commutes with pooling
    for padding, equivariant in (("circular", True), ("zeros", False)):
        net = EquirectUNet(width=0.125, num_pools=2, padding=padding, pack=pack).eval()
        with torch.no_grad():
            out, rolled = net(x)[0], net(x.roll(shift, dims=3))[0]
        # float32 through a whole UNet: 1e-5; without wrap-around the error is O(1) at the seam
        assert torch.allclose(rolled, out.roll(shift, dims=3), atol=1e-5) is equivariant
        # one layer: with wrap-around the first column sees the last one, so any roll commutes
        conv = net.encoder[0][0].conv1.conv
        y = torch.rand(1, conv.in_channels, 8, 16)
        with torch.no_grad():
            assert (
                torch.allclose(conv(y.roll(1, dims=3)), conv(y).roll(1, dims=3), atol=1e-6)
                is equivariant
            )


def test_packed_control_predicts_pack_squared_depths_per_position():
    net = EquirectUNet(width=0.125, num_pools=2, pack=4)
    assert net.encoder[0][0].conv1.conv.in_channels == 3 * 16 and net.heads["0"].out_channels == 16
    out = net(torch.rand(2, 3, 32, 64))
    assert [tuple(o.shape) for o in out] == [(2, 1, 32, 64), (2, 1, 16, 32)]
    with pytest.raises(ValueError, match="divisible by 16"):
        net(torch.rand(1, 3, 24, 48))
    with pytest.raises(ValueError, match="padding must be one of"):
        EquirectUNet(padding="reflect")
    with pytest.raises(ValueError, match="pack must be a positive integer"):
        EquirectUNet(pack=0)
