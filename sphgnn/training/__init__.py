"""The training loop (:mod:`.trainer`), its run folder (:mod:`.run_folder`) and the folder's lock
(:mod:`.lock`); what it shares
with prediction and evaluation (config, builders, checkpoints, evaluation) is :mod:`sphgnn.runtime`.
"""

from .trainer import (
    DIVERGED_FACTOR,
    STOP_SIGNALS,
    EpochSampler,
    Trainer,
    TrainingDiverged,
    TrainingInterrupted,
)

__all__ = [
    "DIVERGED_FACTOR",
    "STOP_SIGNALS",
    "EpochSampler",
    "Trainer",
    "TrainingDiverged",
    "TrainingInterrupted",
]
