"""Checkpoints: written atomically (a kill mid-write leaves the previous file intact), read with
clear errors.

A checkpoint holds tensors and plain data only (dicts, lists, tuples, numbers, strings) and is read
with ``torch.load(weights_only=True)``: a file that carries anything else, code included, is refused
without being run.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import torch

from .._io import atomic_write_bytes, check_regular_file
from .build import build_model
from .config import Config, ConfigError, apply_overrides

FORMAT = 2
"""Version 2: plain data only (version 1 held numpy objects and was read by full unpickling)."""


def save_checkpoint(path: str | Path, state: dict) -> Path:
    """Write ``state`` (tensors and plain data) with the format tag, atomically; returns the
    path."""
    buf = io.BytesIO()
    torch.save({"format": FORMAT, **state}, buf)
    return atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint without unpickling code (``weights_only=True``); a clear ValueError
    otherwise."""
    path = Path(path)
    if path.is_dir():
        hint = (
            " (a run folder: pass its best.pt or last.pt)" if (path / "last.pt").is_file() else ""
        )
        raise ValueError(f"checkpoint {path} is a folder, not a checkpoint file{hint}")
    check_regular_file(path, "a checkpoint file", label="checkpoint ")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":  # torch.save's zip container
        raise ValueError(
            f"checkpoint {path} is not a PyTorch checkpoint file (a best.pt / last.pt written by "
            "training" + (", not an ONNX file" if path.suffix.lower() == ".onnx" else "") + ")"
        )
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        # no object refused by the weights-only unpickler: not a checkpoint at all
        if "GLOBAL" not in str(exc):
            raise ValueError(
                f"checkpoint {path} is not a readable sphgnn checkpoint: "
                f"{str(exc).splitlines()[0].split('. In PyTorch')[0]}"
            ) from exc
        raise ValueError(
            f"checkpoint {path} holds objects other than tensors and plain data (a checkpoint of "
            f"sphgnn before format {FORMAT}, or not written by sphgnn): refused, since loading it "
            "could run code"
        ) from exc
    except Exception as exc:  # noqa: BLE001 - any other read failure means the same to the user
        raise ValueError(f"checkpoint {path} is not a readable sphgnn checkpoint: {exc}") from exc
    if not isinstance(state, dict) or "model" not in state:
        raise ValueError(f"checkpoint {path} is not a sphgnn checkpoint (no model weights)")
    if state.get("format") != FORMAT:
        raise ValueError(
            f"checkpoint {path} has format {state.get('format')!r}, "
            f"this sphgnn reads format {FORMAT}"
        )
    return state


def checkpoint_config(state: dict, path: str | Path = "checkpoint") -> Config:
    """The run config stored in a loaded checkpoint, checked like a config file."""
    if not isinstance(state.get("config"), dict):
        raise ValueError(f"checkpoint {path} holds no run config (key 'config')")
    try:
        return Config.from_dict(state["config"])
    except ConfigError as exc:
        raise ValueError(f"checkpoint {path}: its config is not valid: {exc}") from None


def load_weights(model: torch.nn.Module, weights: dict, source: str | Path, config: Config) -> None:
    """``model.load_state_dict(weights)``, or one ValueError line saying that the weights from
    ``source`` do not fit ``config``'s model (instead of a page of size mismatches)."""
    try:
        model.load_state_dict(weights)
    except RuntimeError as exc:
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        detail = lines[1] if len(lines) > 1 else lines[0] if lines else "mismatch"
        m = config.model
        raise ValueError(
            f"{source}: the weights do not fit the config's model ({m.name}, mr={m.mr}, "
            f"tr={m.tr}, width={m.width:g}, kernel={m.kernel}): {detail[:200]}"
        ) from None


SPHERE_MODELS = ("spheredepth", "fusion")
"""The models whose output lives on the icosphere: their checkpoints record its faces."""


def sphere_record(config: Config) -> dict | None:
    """What a checkpoint records of the sphere its model predicts on: the faces of level MR and
    the depths per face (4^TR); ``None`` for a model without one. The weights of a mesh conv fit
    any level, so this record is what tells a config that disagrees with its training."""
    m = config.model
    if m.name not in SPHERE_MODELS:
        return None
    return {"faces": 20 * 4**m.mr, "depths_per_face": 4**m.tr}


def check_sphere(state: dict, config: Config, source: str | Path) -> None:
    """Refuse a config whose sphere is not the one the checkpoint's weights were trained on."""
    recorded, wanted = state.get("sphere"), sphere_record(config)
    if recorded is not None and wanted is not None and recorded != wanted:
        raise ValueError(
            f"{source} was trained on {recorded['faces']} faces x {recorded['depths_per_face']} "
            f"depths; the config asks for {wanted['faces']} x {wanted['depths_per_face']} "
            f"(model.mr={config.model.mr}, model.tr={config.model.tr}): the weights would run "
            "at a resolution they never saw; keep the run's model.mr and model.tr"
        )


def load_model(
    checkpoint: str | Path, device: str | torch.device = "cpu", overrides: list[str] = ()
) -> tuple[torch.nn.Module, Config]:
    """The trained model of a checkpoint (eval mode, on ``device``) and its run config.

    ``overrides`` (``key=value``) change the config before the model is built (e.g. ``data.root``).
    A checkpoint whose weights do not fit its config is refused in one line.
    """
    state = load_checkpoint(checkpoint, map_location=device)
    config = apply_overrides(checkpoint_config(state, checkpoint), list(overrides))
    check_sphere(state, config, f"checkpoint {checkpoint}")
    model = build_model(config)
    load_weights(model, state["model"], f"checkpoint {checkpoint}", config)
    return model.to(device).eval(), config


__all__ = [
    "FORMAT",
    "SPHERE_MODELS",
    "check_sphere",
    "checkpoint_config",
    "load_checkpoint",
    "load_model",
    "load_weights",
    "save_checkpoint",
    "sphere_record",
]
