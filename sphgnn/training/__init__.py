"""Training, evaluation and inference: what ``scripts/train.py``, ``evaluate.py`` and ``predict.py`` run."""
from .build import build_dataset, build_model, build_sampler, resolve_device
from .checkpoint import load_checkpoint, save_checkpoint
from .config import DEFAULTS, ConfigError, load_config
from .evaluation import evaluate, to_equirect
from .trainer import EpochSampler, Trainer

__all__ = ["ConfigError", "DEFAULTS", "EpochSampler", "Trainer", "build_dataset", "build_model", "build_sampler",
           "evaluate", "load_checkpoint", "load_config", "resolve_device", "save_checkpoint", "to_equirect"]
