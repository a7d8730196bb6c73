"""What every use of a trained run stands on: the typed run config, the model and dataset
builders, checkpoints, domains (what a model eats and how its output becomes a depth map),
precision, the ONNX file, and the evaluation protocol. Training, prediction, export and the study
all import from here; nothing here imports the training loop.

Modules, each importing only those before it: :mod:`.config` -> :mod:`.build` ->
:mod:`.checkpoint`, :mod:`.precision` -> :mod:`.domains` -> :mod:`.onnx` -> :mod:`.evaluation`.
"""

from .build import build_dataset, build_model, build_to_sphere, example_input, resolve_device
from .checkpoint import load_checkpoint, load_model, save_checkpoint
from .config import Config, ConfigError, apply_overrides, load_config
from .domains import INTERPOLATIONS, build_domain, to_equirect
from .evaluation import evaluate, evaluate_checkpoint

__all__ = [
    "INTERPOLATIONS",
    "Config",
    "ConfigError",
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
