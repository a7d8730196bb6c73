"""Run configuration: one typed tree of dataclasses, read from YAML with ``--set key=value``
overrides.

:class:`Config` holds five sections (:class:`DataConfig`, :class:`ModelConfig`, :class:`LossConfig`,
:class:`TrainConfig`, :class:`OutputConfig`) and ``seed``; the code reads it by attribute
(``config.train.lr``). The dataclasses are the schema: a key that is not in them is an error that
names the closest keys, a value of the wrong type or outside a field's choices (``Literal``) is an
error that names the key, and :meth:`Config.validate` checks every value and their combinations in
one place (it runs whenever a config is loaded, overridden or read back from a checkpoint).

A YAML file may start from another with ``base: other.yaml`` (a path relative to it). Plain
dataclasses and ``typing`` rather than OmegaConf or pydantic: the schema is small and flat, the
checks it needs fit in this module, and checkpoints keep holding plain dicts
(:meth:`Config.to_dict`).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import yaml

from ..data import DATASETS
from ..losses import LOSSES
from ..mesh import DEFAULT_LABELLING, LABELLINGS
from ..metrics import METRICS, MIN_DEPTH
from ..models import MODELS
from ..models.equirect_unet import PADDINGS
from ..models.fusion import EXCHANGES, EXCHANGES_OF_HEAD, HEADS
from ..models.sphere_depth import HEAD_STAGES
from ..nn import KERNELS
from ..nn.pool import UNPOOL_MODES
from ..sampling import spherical_resolution
from .precision import PRECISIONS

INTERPOLATIONS = ("smooth", "nearest")
"""How a sphere prediction becomes an equirectangular map
(:func:`sphgnn.sampling.sphere_to_equirect`):
``"smooth"`` interpolates across the faces of SR (barycentric over vertex averages), ``"nearest"``
gives every pixel its face's value (the paper's output; the mesh's facets show)."""

SCHEDULERS = ("none", "cosine")
"""``train.scheduler``: a constant learning rate, or cosine annealing to the last step."""

# Each choice of the schema below is its registry's keys (``Literal[tuple]`` unpacks them), so a
# kernel, model or dataset added to its registry is a valid config value without a second list.


class ConfigError(ValueError):
    """A config file, override or value that does not fit the schema."""


@dataclass
class DataConfig:
    """Where the panoramas come from, their size and the valid depth range."""

    dataset: Literal[tuple(DATASETS)] = "synthetic"
    root: str | None = None  # dataset root (real datasets)
    train_split: str | None = (
        None  # split list files (Matterport3D, 3D60; optional for Stanford2D3D)
    )
    val_split: str | None = None
    test_split: str | None = None
    height: int = 64  # panoramas are resized to height x width; height sets SR (Table 1)
    width: int = 128
    min_depth: float = MIN_DEPTH  # valid targets and pixels: min_depth < gt <= max_depth (m)
    max_depth: float = 16.0
    synthetic_seed: int = 0
    synthetic_sizes: list[int] = field(default_factory=lambda: [400, 40, 40])  # train, val, test
    cache_dir: str | None = None  # keep rendered synthetic panoramas here
    memory_cache_mb: float = 1024.0  # and in memory, up to this many MiB per process (0: none)
    jitter: bool = True
    # random 3-D rotation up to this angle on top of the paper's yaw + flip: tilted cameras
    # (docs/results.md: it keeps level accuracy within the paired spread and wins 10 and 20 degree
    # tilts); 0 trains level, as the paper (configs/3d60.yaml)
    rotation_degrees: float = 20.0
    num_workers: int = 0


@dataclass
class ModelConfig:
    """The network: SphereDepth's UNet on the icosphere, the equirectangular 2-D baseline, or the
    fusion of the two (a grid branch and a mesh branch, :class:`~sphgnn.models.FusionUNet`)."""

    name: Literal[tuple(MODELS)] = "spheredepth"
    mr: int = (
        4  # mesh resolution; mr + tr <= SR of the panoramas (also the baseline's sphere metrics)
    )
    tr: int = 1  # triangle resolution: 4^tr samples per face
    width: float = 0.3  # multiplies every channel count (1.0 is the paper)
    num_pools: int = 3
    kernel: Literal[tuple(KERNELS)] = "oriented"  # mesh: the paper's, one weight set
    labelling: Literal[LABELLINGS] = DEFAULT_LABELLING
    unpool: Literal[UNPOOL_MODES] = "copy"
    interpolation: Literal[INTERPOLATIONS] = "smooth"  # sphere output -> map (nearest: facets)
    padding: Literal[PADDINGS] = "zeros"  # grid models only (circular wraps longitude)
    pack: int = 1  # grid models only: pixel_unshuffle factor (4 = the 2-D twin of TR 2)
    grid_width: float = 0.12  # fusion only: the grid branch's width (model.width: the mesh's)
    exchange: Literal[EXCHANGES] = "both"  # fusion only
    head: Literal[HEADS] = "equirect"  # fusion only: the branch that predicts
    exchange_stages: list[int] | None = None  # fusion only: stages that exchange (None: all)
    activation_checkpointing: bool = False  # recompute blocks in the backward pass (saves memory)


@dataclass
class LossConfig:
    """The depth loss and the weight of each output stage."""

    kind: Literal[LOSSES] = "log"
    weights: list[float] = field(default_factory=lambda: [1.0, 0.5, 0.25, 0.125])  # finest first
    berhu_c: float = 0.2


@dataclass
class TrainConfig:
    """Optimisation, validation and the device."""

    epochs: int = 12
    batch_size: int = 4
    lr: float = 4.0e-4
    weight_decay: float = 0.0
    scheduler: Literal[SCHEDULERS] = "cosine"
    amp: bool = False  # float16 mixed precision with a loss scaler (CUDA only)
    precision: Literal[PRECISIONS] = "fp32"  # bf16: autocast, fp32 weights (CPU AMX, GPUs)
    compile: bool = False  # torch.compile the forward pass and the loss (the kernels kept)
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    log_every: int = 10  # steps between logged losses
    val_every: int = 1  # epochs between validations
    val_limit: int | None = None  # validate on at most this many panoramas
    best_metric: str = "MRE"  # a name of sphgnn.metrics.METRICS
    init_from: str | None = None  # checkpoint whose weights start the run (fine-tuning)
    max_steps: int | None = (
        None  # stop (and save) after this many optimizer steps in one invocation
    )
    save_every_steps: int | None = None  # also save last.pt every N steps (bounds a kill -9's loss)
    panels: int = 4  # validation image panels written to TensorBoard


@dataclass
class OutputConfig:
    """Where a run's folder goes: ``<dir>/<name>``."""

    dir: str = "runs"
    name: str | None = None  # default: the config file's name ("synthetic" for the defaults)


DEVICE = re.compile(r"^(auto|cpu|cuda(:\d+)?)$")


@dataclass
class Config:
    """A whole run: ``seed`` and the five sections. Build it with :func:`load_config`.

    The defaults are the synthetic default run (``configs/synthetic.yaml`` spells them out): a
    CPU-sized SphereDepth {MR 4, TR 1} on 64 x 128 synthetic panoramas.
    """

    seed: int = 0
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    output: OutputConfig = field(default_factory=OutputConfig)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dicts (what checkpoints and ``config.yaml`` hold)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, tree: dict[str, Any]) -> Config:
        """Defaults updated by ``tree`` (checked like a YAML file)."""
        config = cls()
        config.update(tree)
        config.validate()
        return config

    def update(self, tree: dict[str, Any]) -> Config:
        """Set the keys of the nested mapping ``tree``, checking names and types (not
        :meth:`validate`)."""
        _merge(self, tree, "")
        return self

    def validate(self) -> Config:
        """Check every value and their combinations; raise :class:`ConfigError` naming the key."""
        self._check_ranges()
        self._check_geometry()
        self._check_settings()
        return self

    def _check_ranges(self) -> None:
        """Every number within its range."""
        d, m, t = self.data, self.model, self.train
        positive = {
            "data.height": d.height,
            "data.width": d.width,
            "data.max_depth": d.max_depth,
            "data.min_depth": d.min_depth,
            "model.width": m.width,
            "model.pack": m.pack,
            "model.grid_width": m.grid_width,
            "train.epochs": t.epochs,
            "train.batch_size": t.batch_size,
            "train.lr": t.lr,
            "train.log_every": t.log_every,
            "train.val_every": t.val_every,
            "loss.berhu_c": self.loss.berhu_c,
        }
        for key, value in positive.items():
            if not value > 0 or not math.isfinite(value):
                raise ConfigError(f"config key {key!r} must be a positive number, got {value!r}")
        non_negative = {
            "data.num_workers": d.num_workers,
            "data.memory_cache_mb": d.memory_cache_mb,
            "train.weight_decay": t.weight_decay,
            "train.panels": t.panels,
            "data.rotation_degrees": d.rotation_degrees,
            "model.mr": m.mr,
            "model.tr": m.tr,
        }
        for key, value in non_negative.items():
            if not value >= 0 or not math.isfinite(value):
                raise ConfigError(f"config key {key!r} must be >= 0, got {value!r}")
        for key, value in {
            "train.val_limit": t.val_limit,
            "train.max_steps": t.max_steps,
            "train.save_every_steps": t.save_every_steps,
        }.items():
            if value is not None and value < 1:
                raise ConfigError(
                    f"config key {key!r} must be null (no limit) or >= 1, got {value!r}"
                )

    def _check_geometry(self) -> None:
        """The depth range, the panorama's size and what the model's levels and pools need."""
        d, m = self.data, self.model
        if d.min_depth >= d.max_depth:
            raise ConfigError(
                f"data.min_depth ({d.min_depth:g}) must be below data.max_depth ({d.max_depth:g})"
            )
        if d.width != 2 * d.height:
            raise ConfigError(
                f"data.width must be 2 x data.height (equirectangular), got {d.height}x{d.width}"
            )
        sr = spherical_resolution(d.height, d.width)
        # finer than the pixels, samples repeat pixels (a coarser sphere is the paper's
        # {MR 5, TR 1} ablation at SR 7)
        if m.mr + m.tr > sr:
            raise ConfigError(
                f"model.mr + model.tr = {m.mr} + {m.tr} exceeds the spherical resolution of "
                f"data.height={d.height} (SR {sr}, Table 1: H = 2^(SR + 1)): raise data.height to "
                f"{2 ** (m.mr + m.tr + 1)} or lower mr / tr"
            )
        if m.num_pools < 1 or (m.name != "equirect_unet" and m.num_pools > m.mr):
            raise ConfigError(
                f"model.num_pools must be in 1..model.mr = {m.mr} (each pool halves the level), "
                f"got {m.num_pools}"
            )
        if m.exchange_stages is not None and (
            not m.exchange_stages or any(not 0 <= s <= m.num_pools for s in m.exchange_stages)
        ):
            raise ConfigError(
                f"model.exchange_stages must list stages in 0..model.num_pools = {m.num_pools} "
                f"(at least one), got {m.exchange_stages}"
            )
        if m.name == "fusion" and m.exchange not in EXCHANGES_OF_HEAD[m.head]:
            raise ConfigError(
                f"model.exchange={m.exchange!r} sends nothing into the predicting branch of "
                f"model.head={m.head!r} (the other branch would be dead weight)"
            )
        step = m.pack * 2**m.num_pools
        if m.name != "spheredepth" and d.height % step:
            raise ConfigError(
                f"data.height={d.height} must be a multiple of model.pack * 2**model.num_pools = "
                f"{step} for model.name={m.name!r} (every pool halves the grid)"
            )

    def _check_settings(self) -> None:
        """The lists, names and choices that ranges do not cover, and what each dataset needs."""
        d, m, t = self.data, self.model, self.train
        if len(d.synthetic_sizes) != 3 or min(d.synthetic_sizes) < 0 or d.synthetic_sizes[0] < 1:
            raise ConfigError(
                f"data.synthetic_sizes must be [train, val, test] counts (train >= 1), "
                f"got {d.synthetic_sizes}"
            )
        stages = min(m.num_pools, HEAD_STAGES)  # output stages with a depth head, both models
        weights = self.loss.weights
        if len(weights) < stages or min(weights) < 0 or not any(weights[:stages]):
            raise ConfigError(
                f"loss.weights needs {stages} non-negative entries (one per output stage, finest "
                f"first; not all zero), got {weights}"
            )
        if t.best_metric not in METRICS:
            raise ConfigError(
                f"train.best_metric must be one of {list(METRICS)}, got {t.best_metric!r}"
            )
        name = self.output.name
        if name is not None and (name in ("", ".", "..") or "/" in name or "\\" in name):
            raise ConfigError(
                f"output.name must be one folder name inside output.dir (no '/', '..' or empty), "
                f"got {name!r}"
            )
        if not DEVICE.match(t.device):
            raise ConfigError(f"train.device must be auto, cpu, cuda or cuda:N, got {t.device!r}")
        if t.amp and t.precision != "fp32":
            raise ConfigError(
                f"train.amp (float16) and train.precision={t.precision} are two mixed precisions: "
                "choose one"
            )
        if d.dataset != "synthetic" and d.root is None:
            raise ConfigError(
                f"data.root (the dataset folder) is required for data.dataset={d.dataset!r}"
            )
        if d.dataset in ("matterport3d", "3d60"):
            for split in ("train", "val", "test"):
                if getattr(d, f"{split}_split") is None:
                    raise ConfigError(
                        f"data.{split}_split (a split list file) is required for {d.dataset}"
                    )


def _flat_keys(node: Any, prefix: str = ""):
    for f in dataclasses.fields(node):
        value = getattr(node, f.name)
        if dataclasses.is_dataclass(value):
            yield from _flat_keys(value, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}"


def _merge(node: Any, update: dict, prefix: str) -> None:
    if not isinstance(update, dict):
        raise ConfigError(
            f"config section {prefix.rstrip('.') or 'root'!r} must be a mapping, got {update!r}"
        )
    hints = get_type_hints(type(node))
    for key, value in update.items():
        name = f"{prefix}{key}"
        if key not in hints:
            close = difflib.get_close_matches(name, list(_flat_keys(Config())), n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise ConfigError(f"unknown config key {name!r}{hint}")
        current = getattr(node, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise ConfigError(f"config key {name!r} is a section, got {value!r}")
            _merge(current, value, name + ".")
        else:
            setattr(node, key, _coerce(name, hints[key], value))


def _coerce(name: str, hint: Any, value: Any) -> Any:
    """``value`` as the type ``hint`` (int accepted for float, "2e-3" strings for float), else an
    error."""
    origin, args = get_origin(hint), get_args(hint)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _coerce(name, inner, value)
    if origin is Literal:
        if value not in args:
            close = difflib.get_close_matches(str(value), [str(a) for a in args], n=1)
            hint_text = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(
                f"config key {name!r} must be one of {', '.join(map(repr, args))}, got {value!r}"
                f"{hint_text}"
            )
        return value
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key {name!r} expects a list, got {value!r}")
        return [_coerce(f"{name}[{i}]", args[0], v) for i, v in enumerate(value)]
    if hint is float:
        if isinstance(value, str):
            try:  # YAML 1.1 reads "2e-3" (no dot) as a string
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, int) and not isinstance(value, bool):
            return float(value)
    if isinstance(value, bool) != (hint is bool) or not isinstance(value, hint):
        raise ConfigError(f"config key {name!r} expects {hint.__name__}, got {value!r}")
    return value


def parse_override(text: str) -> dict:
    """``"train.epochs=2"`` -> ``{"train": {"epochs": 2}}`` (the value is read as YAML)."""
    if "=" not in text:
        raise ConfigError(f"override must look like key.sub=value, got {text!r}")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(
            f"override {text!r}: the value is not valid YAML ({problem}; quote a string, close a "
            "list)"
        ) from None
    tree: dict = {}
    node = tree
    parts = key.strip().split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return tree


def _layers(path: Path, seen: tuple[Path, ...] = ()) -> list[dict]:
    """The mappings of ``path`` and of the files it names with ``base:`` (relative to it), base
    first."""
    if not path.is_file():
        raise ConfigError(f"config file {path} not found")
    if path.resolve() in seen:
        raise ConfigError(f"config file {path} includes itself through 'base'")
    try:
        loaded = yaml.safe_load(path.read_text(encoding="utf-8-sig")) or {}  # a BOM is no key
    except UnicodeDecodeError:
        raise ConfigError(f"config file {path} is not text (a YAML config is UTF-8)") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"config file {path} is not valid YAML{where}: {problem}") from None
    if not isinstance(loaded, dict):
        raise ConfigError(f"config file {path} must hold a mapping, got {type(loaded).__name__}")
    base = loaded.pop("base", None)
    if base is None:
        return [loaded]
    if not isinstance(base, str) or not base.strip():
        raise ConfigError(
            f"config file {path}: 'base' must be the path of another config (relative to this "
            f"file), got {base!r}"
        )
    return _layers(path.parent / base, (*seen, path.resolve())) + [loaded]


def apply_overrides(config: Config, overrides: list[str]) -> Config:
    """Apply ``key=value`` overrides in place and validate; returns ``config``."""
    for text in overrides:
        config.update(parse_override(text))
    return config.validate()


def load_config(path: str | Path | None = None, overrides: list[str] = ()) -> Config:
    """Defaults, then the YAML file ``path`` (if given), then each ``key=value`` override;
    validated."""
    config = Config()
    if path is not None:
        path = Path(path)
        for layer in _layers(path):
            try:
                config.update(layer)
            except ConfigError as exc:
                raise ConfigError(f"{path}: {exc}") from None
    for text in overrides:
        config.update(parse_override(text))
    if config.output.name is None:
        config.output.name = "synthetic" if path is None else path.stem
    return config.validate()


RESUMABLE: frozenset[str] = frozenset(
    {
        "train.epochs",  # train longer (a cosine schedule is stretched to the new end)
        "train.max_steps",
        "train.save_every_steps",
        "train.log_every",
        "train.val_every",
        "train.val_limit",
        "train.panels",
        "train.device",
        "train.compile",  # how fast (compiled steps round their own way: exact only unchanged)
        "data.root",  # the data moved
        "data.train_split",
        "data.val_split",
        "data.test_split",
        "data.cache_dir",
        "data.memory_cache_mb",
        "data.num_workers",
        "output.dir",  # the run folder moved
        "output.name",
    }
)
"""The keys ``--resume`` may change: how long, where and how fast, never what is trained."""


def config_changes(old: Config, new: Config) -> dict[str, tuple[Any, Any]]:
    """``{"section.key": (old value, new value)}`` for every key that differs."""
    flat_old, flat_new = _flatten(old.to_dict()), _flatten(new.to_dict())
    return {k: (flat_old[k], flat_new[k]) for k in flat_new if flat_old.get(k) != flat_new[k]}


def check_resumable(old: Config, new: Config) -> dict[str, tuple[Any, Any]]:
    """The changes of ``new`` against the run's ``old`` config, if all are in :data:`RESUMABLE`;
    else a :class:`ConfigError` that names the others."""
    changes = config_changes(old, new)
    refused = {k: v for k, v in changes.items() if k not in RESUMABLE}
    if refused:
        shown = ", ".join(f"{k} ({a!r} -> {b!r})" for k, (a, b) in refused.items())
        raise ConfigError(
            f"--resume cannot change {shown}: a resumed run keeps what it trains (it may change "
            f"{', '.join(sorted(RESUMABLE))}); start a new run with another output.name instead"
        )
    return changes


def _flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    flat = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def dump_config(config: Config) -> str:
    """The YAML text of ``config`` (every key, in schema order)."""
    return yaml.safe_dump(config.to_dict(), sort_keys=False)


__all__ = [
    "Config",
    "ConfigError",
    "DataConfig",
    "LossConfig",
    "ModelConfig",
    "OutputConfig",
    "RESUMABLE",
    "TrainConfig",
    "apply_overrides",
    "check_resumable",
    "config_changes",
    "dump_config",
    "load_config",
    "parse_override",
]
