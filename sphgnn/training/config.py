"""Run configuration: YAML files in ``configs/`` over :data:`DEFAULTS`, with ``--set key=value`` overrides.

The defaults are the schema: a key that is not in them is an error naming the closest keys, and
so is a value whose type differs from the default's (ints are accepted where floats are expected).
A config file may start from another with ``base: other.yaml`` (a path relative to it).
"""
from __future__ import annotations

import copy
import difflib
from pathlib import Path
from typing import Any

import yaml

DEFAULTS: dict[str, Any] = {
    "seed": 0,
    "data": {
        "dataset": "synthetic",  # synthetic | stanford2d3d | matterport3d | 3d60
        "root": None,  # dataset root (real datasets)
        "train_split": None,  # split list files (Matterport3D, 3D60; optional for Stanford2D3D)
        "val_split": None,
        "test_split": None,
        "height": 64,
        "width": 128,
        "max_depth": 16.0,  # valid targets (0.1, max_depth]; also the evaluation cap
        "synthetic_seed": 0,
        "synthetic_sizes": [400, 40, 40],  # train, val, test panoramas
        "cache_dir": None,  # keep rendered synthetic panoramas here
        "jitter": True,
        "rotation_degrees": 0.0,  # random 3-D rotation on top of the paper's yaw + flip
        "num_workers": 0,
    },
    "model": {
        "name": "spheredepth",
        "mr": 3,
        "tr": 2,
        "width": 0.25,
        "num_pools": 3,
        "kernel": "oriented",  # oriented | mesh (the paper's, one weight set) | subdivnet
        "labelling": "north",  # north | canonical | native
        "unpool": "copy",  # copy | smooth
        "interpolation": "smooth",  # sphere output -> equirect map: smooth | nearest (the paper's facets)
        "padding": "zeros",  # equirect_unet only: zeros | circular (wraps longitude)
        "pack": 1,  # equirect_unet only: pixel_unshuffle factor (4 = the 2-D twin of TR 2)
        "checkpoint": False,
    },
    "loss": {
        "kind": "log",  # log | abs | berhu
        "weights": [1.0, 0.5, 0.25, 0.125],  # per output stage, finest first (extra entries unused)
        "berhu_c": 0.2,
    },
    "train": {
        "epochs": 10,
        "batch_size": 4,
        "lr": 4.0e-4,
        "weight_decay": 0.0,
        "scheduler": "none",  # none | cosine
        "amp": False,  # mixed precision (CUDA only)
        "device": "auto",  # auto | cpu | cuda | cuda:N
        "log_every": 10,  # steps between logged losses
        "val_every": 1,  # epochs between validations
        "val_limit": None,  # validate on at most this many panoramas
        "best_metric": "MRE",
        "init_from": None,  # checkpoint whose weights start the run (fine-tuning)
        "max_steps": None,  # stop (and save) after this many optimizer steps in this invocation
        "panels": 4,  # validation image panels written to TensorBoard
    },
    "output": {
        "dir": "runs",
        "name": None,  # default: the config file's name
    },
}


class ConfigError(ValueError):
    """A config file or override that does not fit the schema."""


def _merge(base: dict, update: dict, prefix: str = "") -> None:
    for key, value in update.items():
        name = f"{prefix}{key}"
        if key not in base:
            close = difflib.get_close_matches(name, list(_flat_keys(DEFAULTS)), n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise ConfigError(f"unknown config key {name!r}{hint}")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"config key {name!r} is a section, got {value!r}")
            _merge(base[key], value, name + ".")
        else:
            base[key] = _check_type(name, base[key], value)


def _check_type(name: str, default: Any, value: Any) -> Any:
    if default is None or value is None:
        return value
    if isinstance(default, bool) != isinstance(value, bool):
        raise ConfigError(f"config key {name!r} expects {type(default).__name__}, got {value!r}")
    if isinstance(default, float) and isinstance(value, int):
        return float(value)
    if isinstance(default, float) and isinstance(value, str):
        try:  # YAML 1.1 reads "2e-3" (no dot) as a string
            return float(value)
        except ValueError:
            pass
    if not isinstance(value, type(default)):
        raise ConfigError(f"config key {name!r} expects {type(default).__name__}, got {value!r}")
    return value


def _flat_keys(tree: dict, prefix: str = ""):
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from _flat_keys(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}"


def parse_override(text: str) -> dict:
    """``"train.epochs=2"`` -> ``{"train": {"epochs": 2}}`` (the value is read as YAML)."""
    if "=" not in text:
        raise ConfigError(f"override must look like key.sub=value, got {text!r}")
    key, raw = text.split("=", 1)
    value = yaml.safe_load(raw) if raw.strip() else None
    tree: dict = {}
    node = tree
    parts = key.strip().split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return tree


def _layers(path: Path, seen: tuple[Path, ...] = ()) -> list[dict]:
    """The mappings of ``path`` and of the files it names with ``base:`` (relative to it), base first."""
    if not path.is_file():
        raise ConfigError(f"config file {path} not found")
    if path.resolve() in seen:
        raise ConfigError(f"config file {path} includes itself through 'base'")
    loaded = yaml.safe_load(path.read_text()) or {}
    if not isinstance(loaded, dict):
        raise ConfigError(f"config file {path} must hold a mapping, got {type(loaded).__name__}")
    base = loaded.pop("base", None)
    if base is None:
        return [loaded]
    return _layers(path.parent / base, (*seen, path.resolve())) + [loaded]


def apply_overrides(config: dict, overrides: list[str]) -> dict:
    """Apply ``key=value`` overrides in place (checked against the schema); returns ``config``."""
    for text in overrides:
        _merge(config, parse_override(text))
    return config


def load_config(path: str | Path | None = None, overrides: list[str] = ()) -> dict:
    """Defaults, then the YAML file ``path`` (if given), then each ``key=value`` override."""
    config = copy.deepcopy(DEFAULTS)
    if path is not None:
        path = Path(path)
        for layer in _layers(path):
            _merge(config, layer)
        if config["output"]["name"] is None:
            config["output"]["name"] = path.stem
    apply_overrides(config, overrides)
    if config["output"]["name"] is None:
        config["output"]["name"] = "run"
    return config


def dump_config(config: dict) -> str:
    return yaml.safe_dump(config, sort_keys=False)


__all__ = ["ConfigError", "DEFAULTS", "apply_overrides", "dump_config", "load_config", "parse_override"]
