"""Checkpoints: written atomically (a kill mid-write leaves the previous file intact), read with clear errors."""
from __future__ import annotations

import io
from pathlib import Path

import torch

from .._io import atomic_write_bytes

FORMAT = 1


def save_checkpoint(path: str | Path, state: dict) -> Path:
    buf = io.BytesIO()
    torch.save({"format": FORMAT, **state}, buf)
    return atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} not found")
    try:
        state = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means the same to the user
        raise ValueError(f"checkpoint {path} is not a readable sphgnn checkpoint: {exc}") from exc
    if not isinstance(state, dict) or state.get("format") != FORMAT or "model" not in state:
        raise ValueError(f"checkpoint {path} is not a sphgnn checkpoint (format {FORMAT})")
    return state


__all__ = ["load_checkpoint", "save_checkpoint"]
