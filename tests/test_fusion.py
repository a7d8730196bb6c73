"""FusionUNet: an equirect branch and a mesh branch exchanging features; its wiring is exact (with
the exchange switched off it is its predicting branch alone), each exchange reaches the output,
and it trains, evaluates and predicts through the one loop."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from sphgnn.data import ToSphere
from sphgnn.inference import DepthPredictor
from sphgnn.models import EquirectUNet, FusionUNet, SphereDepthUNet
from sphgnn.runtime import ConfigError, build_model, evaluate_checkpoint, load_config, load_model
from sphgnn.runtime.domains import EquirectDomain, ImageToSphereDomain, build_domain
from sphgnn.runtime.onnx import export_onnx
from sphgnn.training import Trainer


def _model(head="equirect", exchange="both", **kw):
    torch.manual_seed(0)
    return FusionUNet(
        3, 1, 32, sphere_width=0.125, grid_width=0.125, head=head, exchange=exchange, **kw
    ).eval()


@pytest.mark.parametrize("head", ["equirect", "sphere"])
def test_shapes_follow_the_predicting_branch(head):
    model = _model(head)
    x = torch.rand(2, 3, 32, 64)
    out = model(x)
    if head == "equirect":
        assert [tuple(o.shape) for o in out] == [(2, 1, 32, 64), (2, 1, 16, 32), (2, 1, 8, 16)]
    else:
        assert [tuple(o.shape) for o in out] == [(2, 1280, 4), (2, 320, 4), (2, 80, 4)]
    assert model.output_stages == [0, 1, 2]
    assert all(bool((o > 0).all()) for o in out)
    # the branch that does not predict has no decoder
    idle = model.sphere if head == "equirect" else model.grid
    assert not idle.decoder and not idle.heads
    assert f"head='{head}'" in repr(model) and "encoder_only=True" in repr(idle)


def test_with_zero_projections_it_is_its_predicting_branch_alone():
    x = torch.rand(2, 3, 32, 64)
    for head in ("equirect", "sphere"):
        model = _model(head)
        fused = model(x)
        with torch.no_grad():
            for p in [*model.to_mesh.parameters(), *model.to_grid.parameters()]:
                p.zero_()
        alone = model.grid(x) if head == "equirect" else model.sphere(model.to_sphere(x))
        for a, b in zip(model(x), alone):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
        assert not torch.allclose(fused[0], alone[0])  # the exchange does change the output


def test_features_cross_only_after_the_exchange_stages():
    # grid head, mesh -> grid only after stage 0: the mesh encoder's later stages reach no output
    x = torch.rand(2, 3, 32, 64)
    model = _model("equirect", "to_grid", exchange_stages=[0])
    assert list(model.to_grid) == ["0"] and not model.to_mesh
    assert "exchange_stages=[0]" in repr(model) and "exchange_stages" not in repr(_model())
    before = model(x)
    with torch.no_grad():
        for p in model.sphere.encoder[1:].parameters():
            p.add_(1.0)
    for a, b in zip(model(x), before):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    with torch.no_grad():  # ... while its first stage still does
        for p in model.sphere.encoder[0].parameters():
            p.add_(1.0)
    assert not torch.allclose(model(x)[0], before[0])
    # every stage, listed or by default, is the same model
    full = _model("equirect", "to_grid", exchange_stages=[3, 2, 0, 1, 1])
    assert full.exchange_stages == (0, 1, 2, 3)
    assert full.state_dict().keys() == _model("equirect", "to_grid").state_dict().keys()
    for bad in ([], [4], [-1], [True]):
        with pytest.raises(ValueError, match="exchange_stages must be stages in 0..num_pools = 3"):
            _model(exchange_stages=bad)


def test_the_config_checks_the_exchange_stages():
    configs = Path(__file__).resolve().parents[1] / "configs"
    config = load_config(configs / "synthetic_fusion.yaml", ["model.exchange_stages=[0, 3]"])
    assert build_model(config).exchange_stages == (0, 3)
    for bad in ("[4]", "[]"):
        with pytest.raises(ConfigError, match="stages in 0..model.num_pools = 3"):
            load_config(configs / "synthetic_fusion.yaml", [f"model.exchange_stages={bad}"])


@pytest.mark.parametrize(
    "head, exchange, other",
    [
        ("equirect", "to_grid", "sphere"),
        ("sphere", "to_sphere", "grid"),
        ("equirect", "both", "sphere"),
    ],
)
def test_the_other_branch_reaches_the_output(head, exchange, other):
    model = _model(head, exchange)
    x = torch.rand(1, 3, 32, 64)
    before = model(x)[0]
    with torch.no_grad():  # perturb the first block of the branch that does not predict
        first = next(getattr(model, other).encoder[0].parameters())
        first.add_(0.5 * torch.randn_like(first))
    assert (model(x)[0] - before).abs().max() > 1e-4
    # and the gradient reaches that branch's weights
    model.train()
    model(x)[0].sum().backward()
    assert first.grad is not None and first.grad.abs().sum() > 0


def test_the_mesh_branch_sees_the_image_as_to_sphere_packs_it():
    model = _model("sphere")
    rgb = np.random.default_rng(0).integers(0, 256, (32, 64, 3), dtype=np.uint8)
    x = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0
    packed = ToSphere(3, 1, labelling=model.sphere.labelling)(rgb, np.ones((32, 64), np.float32))
    # OpenCV's bilinear weights are quantised to 1/32 pixel
    torch.testing.assert_close(model.to_sphere(x)[0], packed["x"], rtol=0, atol=2 / 32)


def test_a_dead_branch_is_refused():
    with pytest.raises(ValueError, match="dead weight"):
        _model("equirect", "to_sphere")
    with pytest.raises(ValueError, match="dead weight"):
        _model("sphere", "to_grid")
    with pytest.raises(ValueError, match="multiple of"):
        FusionUNet(3, 1, 36)
    with pytest.raises(ValueError, match=r"\[B, 3, 32, 64\]"):
        _model()(torch.rand(1, 3, 64, 128))


def test_config_builds_the_fusion_model_and_its_domain(tiny_config, tmp_path):
    cfg = tiny_config(
        tmp_path, "model.name=fusion", "model.grid_width=0.1", "model.padding=circular"
    )
    model = build_model(cfg)
    assert isinstance(model, FusionUNet) and isinstance(model.grid, EquirectUNet)
    assert isinstance(model.sphere, SphereDepthUNet) and model.grid.padding == "circular"
    assert isinstance(build_domain(cfg), EquirectDomain)
    assert build_domain(cfg).stages == model.output_stages
    cfg = tiny_config(tmp_path, "model.name=fusion", "model.head=sphere")
    assert isinstance(build_domain(cfg), ImageToSphereDomain)
    with pytest.raises(ConfigError, match="model.exchange"):
        tiny_config(tmp_path, "model.name=fusion", "model.exchange=to_sphere")
    with pytest.raises(ConfigError, match="multiple of"):
        tiny_config(tmp_path, "model.name=fusion", "model.pack=3")  # 32 rows, 3 pools, 3x3


@pytest.mark.slow
@pytest.mark.parametrize("head", ["equirect", "sphere"])
def test_fusion_trains_evaluates_and_tilts_through_the_one_loop(tiny_config, tmp_path, head):
    cfg = tiny_config(tmp_path, "model.name=fusion", f"model.head={head}", "model.padding=circular")
    trainer = Trainer(cfg, progress=False)
    trainer.fit()
    losses = [h["train_loss"] for h in trainer.history]
    assert np.isfinite(losses).all() and losses[-1] < losses[0]
    best = tmp_path / "run" / "best.pt"
    level = evaluate_checkpoint(best, "test", out_dir=tmp_path / "level", baseline=True)
    evaluate_checkpoint(best, "test", out_dir=tmp_path / "tilted", tilt=20)
    assert level["methods"]["fusion"]["images"] == 2
    stored = json.loads((tmp_path / "tilted" / "metrics.json").read_text())
    assert stored["tilt"] == {"degrees": 20, "pitch": 0.0, "roll": 0.0}
    rgb = np.random.default_rng(0).integers(0, 256, (50, 100, 3), dtype=np.uint8)
    depth = DepthPredictor(best).predict(rgb)
    assert depth.shape == (50, 100) and np.isfinite(depth).all() and depth.min() > 0
    if head == "equirect":  # the whole model, tap tables included, as one ONNX graph
        pytest.importorskip("onnxruntime")
        model, config = load_model(best)
        assert export_onnx(model, config, tmp_path / "fusion.onnx")["max_abs_diff"] < 1e-4
    assert (
        stored["methods"]["fusion"]["equirect"]["MRE"]
        != level["methods"]["fusion"]["equirect"]["MRE"]
    )
