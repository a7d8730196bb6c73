"""ONNX export: the whole model with its gather maps, equal to PyTorch, usable by predict and
evaluate (runs when onnxruntime is installed, as `make test` installs it)."""

import numpy as np
import pytest

from sphgnn.cli.export import main as export_main
from sphgnn.data import render_panorama
from sphgnn.inference import DepthPredictor
from sphgnn.runtime import evaluate_checkpoint, load_model

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")


@pytest.fixture(scope="module")
def exported(checkpoint, tmp_path_factory):
    path = tmp_path_factory.mktemp("onnx") / "model.onnx"
    assert export_main([str(checkpoint), str(path)]) == 0
    return path


def test_the_exported_model_equals_pytorch_and_carries_its_config(checkpoint, exported, capsys):
    from sphgnn.runtime.onnx import OnnxModel, export_onnx

    result = export_onnx(*load_model(checkpoint), exported.with_name("again.onnx"))
    assert result["max_abs_diff"] < 1e-4  # float32 kernels of two runtimes
    onnx_model = OnnxModel(exported)
    torch_predictor = DepthPredictor(checkpoint)
    assert onnx_model.config == torch_predictor.config
    rgb, _ = render_panorama(3, 4, 32, 64)
    a = torch_predictor.predict(rgb)
    b = DepthPredictor(exported).predict(rgb)
    np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-5)
    assert export_main([str(checkpoint), str(exported)]) == 2  # no silent overwrite
    assert "exists" in capsys.readouterr().err


def test_an_onnx_file_runs_without_building_a_network(checkpoint, exported, monkeypatch):
    import sphgnn.runtime.build

    reference = DepthPredictor(exported)
    rgb, _ = render_panorama(3, 4, 32, 64)
    expected = reference.predict(rgb)

    def no_network(*args, **kwargs):
        raise AssertionError("an ONNX load built a PyTorch network")

    for module in ("sphgnn.runtime.build", "sphgnn.runtime.checkpoint", "sphgnn.runtime.onnx"):
        monkeypatch.setattr(f"{module}.build_model", no_network, raising=False)
    assert sphgnn.runtime.build.build_model is no_network
    np.testing.assert_array_equal(DepthPredictor(exported).predict(rgb), expected)
    with pytest.raises(AssertionError, match="built a PyTorch network"):
        DepthPredictor(checkpoint)  # the patch bites where a network is built


def test_evaluate_runs_the_onnx_file_like_the_checkpoint(checkpoint, exported, tmp_path):
    a = evaluate_checkpoint(checkpoint, "test", out_dir=tmp_path / "pt")["methods"]["SphereDepth"]
    b = evaluate_checkpoint(exported, "test", out_dir=tmp_path / "onnx")["methods"]["SphereDepth"]
    for k, v in a["equirect"].items():
        assert b["equirect"][k] == pytest.approx(v, rel=1e-4)
    with pytest.raises(ValueError, match="applies to PyTorch checkpoints"):
        evaluate_checkpoint(exported, "test", out_dir=tmp_path / "x", precision="bf16")
    # the ONNX file runs as exported: an override of its model is refused, not ignored
    with pytest.raises(ValueError, match=r"runs the model as exported: --set model.width cannot"):
        evaluate_checkpoint(exported, "test", ["model.width=0.5"], out_dir=tmp_path / "x")
    data_only = evaluate_checkpoint(
        exported, "test", ["data.num_workers=0"], out_dir=tmp_path / "d"
    )
    assert data_only["methods"]["SphereDepth"]["images"] == b["images"]
