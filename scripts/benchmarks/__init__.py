"""The sections of ``scripts/benchmark.py``, one module per subject over the shared timers of
:mod:`.common` (and ``studies.profiling``)."""

from __future__ import annotations

from collections.abc import Callable

from .data import section_data
from .device import section_device
from .geometry import section_geometry
from .inference import section_inference
from .layers import section_layers
from .memory import section_memory
from .model import section_model
from .peers import section_peers
from .predict import section_predict
from .training import section_throughput, section_training

SECTIONS: dict[str, Callable[[int], list[str]]] = {
    "geometry": section_geometry,
    "layers": section_layers,
    "model": section_model,
    "training": section_training,
    "throughput": section_throughput,
    "memory": section_memory,
    "peers": section_peers,
    "inference": section_inference,
    "data": section_data,
    "predict": section_predict,
}
"""The CPU sections, in the order of docs/benchmarks.md; ``device`` (an accelerator, with
``--device``) runs only when asked for."""


__all__ = ["SECTIONS", "section_device"]
