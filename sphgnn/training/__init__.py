"""Training and evaluation: the typed run config, model and dataset builders, checkpoints, the loop.

Modules, each importing only those before it: :mod:`.config` -> :mod:`.build` ->
:mod:`.checkpoint` -> :mod:`.lock`, :mod:`.precision` -> :mod:`.domains` -> :mod:`.export` ->
:mod:`.evaluation` -> :mod:`.trainer`.
"""

from .build import build_dataset, build_model, build_to_sphere, example_input, resolve_device
from .checkpoint import load_checkpoint, load_model, save_checkpoint
from .config import Config, ConfigError, apply_overrides, load_config
from .domains import INTERPOLATIONS, build_domain, to_equirect
from .evaluation import evaluate, evaluate_checkpoint
from .trainer import EpochSampler, Trainer, TrainingDiverged, TrainingInterrupted

__all__ = [
    "INTERPOLATIONS",
    "Config",
    "ConfigError",
    "EpochSampler",
    "Trainer",
    "TrainingDiverged",
    "TrainingInterrupted",
    "apply_overrides",
    "build_dataset",
    "build_domain",
    "build_model",
    "build_to_sphere",
    "evaluate",
    "evaluate_checkpoint",
    "example_input",
    "load_checkpoint",
    "load_config",
    "load_model",
    "resolve_device",
    "save_checkpoint",
    "to_equirect",
]
