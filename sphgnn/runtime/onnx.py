"""ONNX export of a trained checkpoint, and its forward pass through onnxruntime.

The exported graph holds the whole model, the per-level gather maps included (they are buffers);
the run's config travels in the file's metadata, so that ``predict.py`` and ``evaluate.py`` take
the ``.onnx`` file where they take a checkpoint. Optional: ``pip install sphgnn[onnx]``.
"""

from __future__ import annotations

import io
import json
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .._io import atomic_write_bytes
from .build import example_input
from .checkpoint import load_model
from .config import Config, ConfigError, apply_overrides, config_changes
from .precision import warn_if_emulated

CONFIG_KEY = "sphgnn.config"
"""Metadata key of the run config (JSON) in an exported file."""


def _require(module: str):
    try:
        return __import__(module)
    except ImportError:
        raise ImportError(
            f"{module} is not installed: ONNX export and inference need `pip install sphgnn[onnx]`"
        ) from None


def export_onnx(
    model: torch.nn.Module, config: Config, path: str | Path, check: bool = True
) -> dict:
    """Write ``model`` (built from ``config``, e.g. by :func:`~sphgnn.runtime.load_model`) to
    ``path``: ONNX, any batch size, ``config`` in the metadata.

    With ``check``, runs the file with onnxruntime on a random batch and returns the largest
    absolute difference from PyTorch of every output (``max_abs_diff``).
    """
    onnx = _require("onnx")
    model = model.cpu().eval()
    x = example_input(config, batch=2)
    stages = [f"depth_{s}" for s in model.output_stages]
    with tempfile.TemporaryDirectory() as tmp:  # the exporter writes the file itself
        raw = Path(tmp) / "model.onnx"
        torch.onnx.export(
            model,
            (x,),
            str(raw),
            dynamo=True,
            input_names=["x"],
            output_names=stages,
            dynamic_shapes={"x": {0: torch.export.Dim("batch")}},
        )
        proto = onnx.load(str(raw))
    entry = proto.metadata_props.add()
    entry.key, entry.value = CONFIG_KEY, json.dumps(config.to_dict())
    buffer = io.BytesIO()
    onnx.save(proto, buffer)
    atomic_write_bytes(path, buffer.getvalue())
    result = {"path": str(path), "outputs": stages, "max_abs_diff": None}
    if check:
        probe = example_input(config, batch=1, seed=1)
        with torch.no_grad():
            expect = model(probe)
        got = OnnxModel(path)(probe)
        result["max_abs_diff"] = max(float((a - b).abs().max()) for a, b in zip(got, expect))
    return result


class OnnxModel:
    """An exported model run by onnxruntime: ``model(x) -> [depth of each output stage]`` as the
    PyTorch model returns them (float32 tensors, CPU); ``config`` is the run's.

    Args:
        path: a file written by :func:`export_onnx`.
    """

    def __init__(self, path: str | Path):
        ort = _require("onnxruntime")
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"ONNX model {path} not found")
        try:
            self.session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own types
            raise ValueError(f"{path} is not a readable ONNX model: {exc}") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        if CONFIG_KEY not in meta:
            raise ValueError(f"{path} holds no sphgnn config: export it with export_onnx")
        self.config = Config.from_dict(json.loads(meta[CONFIG_KEY]))
        self.path = path

    def __call__(self, x: Tensor) -> list[Tensor]:
        """Run the model on a batch ``x`` (the PyTorch model's input)."""
        feed = {"x": np.ascontiguousarray(x.detach().float().cpu().numpy())}
        return [torch.from_numpy(o) for o in self.session.run(None, feed)]


def load_for_inference(
    path: str | Path,
    device: torch.device | str = "cpu",
    overrides: list[str] = (),
    precision: str = "fp32",
) -> tuple[Callable[[Tensor], list[Tensor]], Config]:
    """``(forward, config)`` of a checkpoint (``.pt``: forward is the trained model, in eval
    mode) or of an exported ``.onnx`` file (forward is an :class:`OnnxModel` on CPU; no network
    is built). ``precision`` other than ``"fp32"`` is refused for an ONNX file, which runs as
    exported."""
    if Path(path).suffix.lower() != ".onnx":
        model, config = load_model(path, device, overrides)
        warn_if_emulated(device, precision, "--precision")
        return model, config
    if precision != "fp32":
        raise ValueError(f"precision {precision!r} applies to PyTorch checkpoints, not {path}")
    forward = OnnxModel(path)
    config = forward.config
    if overrides:
        config = apply_overrides(Config.from_dict(forward.config.to_dict()), list(overrides))
        reads_image = config.model.name != "spheredepth"  # its input has the image's size
        fixed = [
            k
            for k in config_changes(forward.config, config)
            if k.startswith("model.") or (reads_image and k in ("data.height", "data.width"))
        ]
        if fixed:
            raise ConfigError(
                f"{path} runs the model as exported: --set {', '.join(fixed)} cannot apply to an "
                "ONNX file (use the .pt checkpoint, or export again)"
            )
    return forward, config


__all__ = ["CONFIG_KEY", "OnnxModel", "export_onnx", "load_for_inference"]
