"""The training loop: Adam, multi-scale loss, validation, TensorBoard, atomic checkpoints, exact
resume, DDP.

Distributed training uses PyTorch's own engine: launched by ``torchrun --nproc_per_node N``, each
process trains on its shard of every epoch (DistributedDataParallel, gloo on CPU, NCCL on GPUs);
rank 0 validates, logs and writes checkpoints.

A run lives in ``<output.dir>/<output.name>/``: ``config.yaml`` (the config of ``last.pt``),
``last.pt`` and ``best.pt``, ``val_metrics.json`` (the last validation), ``history.json`` (every
validation with the mean training loss since the one before), ``resumes.json`` (what each
``--resume`` changed) and ``tb/`` (TensorBoard). One process trains into a folder at a time, and a
folder that holds a run is continued with ``resume`` or started again with ``overwrite``, never
replaced silently (:class:`~sphgnn.training.run_folder.RunFolder`).

``resume`` continues exactly where ``last.pt`` stopped: weights, optimizer, scheduler, epoch,
position inside the epoch, a validation still due, and RNG states; the data order and the
augmentations depend only on (seed, epoch, index). Ctrl-C is taken between steps (or between
validation batches), so the saved state is never half a step.
"""

from __future__ import annotations

import datetime
import json
import logging
import math
import os
import random
import signal
import threading
import time
import weakref
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor
from torch.utils.data import DataLoader, Sampler
from tqdm import tqdm

from .._io import atomic_write_bytes
from ..data.datasets import warn_shared
from ..losses import multi_scale_loss
from ..metrics import HIGHER_IS_BETTER
from ..nn.tracing import prepare_to_compile
from ..runtime.build import (
    build_dataset,
    build_model,
    build_to_sphere,
    check_trainable,
    resolve_device,
)
from ..runtime.checkpoint import (
    checkpoint_config,
    load_checkpoint,
    load_weights,
    save_checkpoint,
    sphere_record,
)
from ..runtime.config import Config, ConfigError, check_resumable, dump_config
from ..runtime.domains import build_domain
from ..runtime.evaluation import evaluate, strict_json
from ..runtime.precision import precision_context, warn_if_emulated
from ..visualize import depth_panel
from .run_folder import RunFolder

log = logging.getLogger(__name__)
"""Run folder and validation lines at INFO (the scripts show them; a library user opts in)."""


STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGUSR1") if hasattr(signal, name)
)
"""Signals that stop training cleanly: Ctrl-C, and what ``timeout``, ``docker stop``, systemd,
Slurm and cluster preemption send before they kill (SIGTERM; SIGUSR1 where a scheduler warns with
it)."""


DIVERGED_FACTOR = 100.0
"""A logged loss this many times the run's first logged loss (or not finite) stops training."""


class TrainingDiverged(RuntimeError):
    """The loss became non-finite or grew :data:`DIVERGED_FACTOR` times its start; nothing of the
    diverged state was saved (``last.pt`` is the last checkpoint before it)."""

    exit_code = 1  # the command line's: the run failed (not its arguments)


class TrainingInterrupted(KeyboardInterrupt):
    """A stop signal (:data:`STOP_SIGNALS`) during :meth:`Trainer.fit`: the state was saved to
    ``checkpoint`` first; resume from ``run_dir``. ``signal`` is the one received."""

    def __init__(self, checkpoint: Path | None, run_dir: Path, signum: int = signal.SIGINT):
        self.signal = signal.Signals(signum)
        super().__init__(
            f"interrupted by {self.signal.name}: saved {checkpoint}; continue with --resume "
            f"{run_dir}"
        )
        self.checkpoint, self.run_dir = checkpoint, run_dir


class EpochSampler(Sampler[int]):
    """A permutation of ``range(n)`` fixed by ``(seed, epoch)``, split across ranks, from position
    ``start``."""

    def __init__(
        self, n: int, seed: int, epoch: int, rank: int = 0, world: int = 1, start: int = 0
    ):
        g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(epoch))
        order = torch.randperm(n, generator=g).tolist()
        order += order[: (-len(order)) % world]  # every rank gets as many samples
        self.indices = order[rank::world][start:]

    def __iter__(self):
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


def _numpy_rng_state() -> dict:
    """numpy's global RNG state as plain data (checkpoints hold tensors and plain data only)."""
    state = np.random.get_state(legacy=False)
    return {
        "bit_generator": state["bit_generator"],
        "key": torch.from_numpy(state["state"]["key"].astype(np.int64)),
        "pos": int(state["state"]["pos"]),
        "has_gauss": int(state["has_gauss"]),
        "gauss": float(state["gauss"]),
    }


def _set_numpy_rng_state(state: dict) -> None:
    np.random.set_state(
        {
            "bit_generator": state["bit_generator"],
            "state": {"key": state["key"].numpy().astype(np.uint32), "pos": state["pos"]},
            "has_gauss": state["has_gauss"],
            "gauss": state["gauss"],
        }
    )


class Trainer:
    """Train the model a config describes.

    Args:
        config: the run (:func:`~sphgnn.training.load_config`).
        resume: a checkpoint file, a run folder (its ``last.pt``) or a checkpoint already loaded
            with :func:`~sphgnn.training.load_checkpoint`. ``config`` may differ from the run's
            own only in :data:`~sphgnn.runtime.config.RESUMABLE` keys (recorded in
            ``resumes.json``).
        progress: show a progress bar per epoch (tqdm, on stderr).
        overwrite: start again in a run folder that already holds a run (its checkpoints, metrics
            and logs are removed, with a log line); without it such a folder is refused.
    """

    def __init__(
        self,
        config: Config,
        resume: str | Path | dict | None = None,
        progress: bool = True,
        overwrite: bool = False,
    ):
        if not isinstance(config, Config):
            raise TypeError(
                f"config must be a sphgnn Config (load_config), got {type(config).__name__}"
            )
        self.config = config.validate()
        self.progress = progress
        self._setup_device()
        self._seed(config.seed)
        state = self._resume_state(resume)
        self.resume_changes = (
            {}
            if state is None
            else check_resumable(checkpoint_config(state, "the resumed checkpoint"), config)
        )
        model = build_model(config)
        check_trainable(config, model, self.device)  # before the weights reach the device
        warn_if_emulated(self.device, config.train.precision, "train.precision")
        self.model = model.to(self.device)
        self.to_sphere = build_to_sphere(config)
        self.domain = build_domain(config)
        self.train_set = build_dataset(config, "train", self.to_sphere)
        self.val_set = build_dataset(config, "val", self.to_sphere)
        if len(self.train_set) == 0:
            raise ConfigError("the training split is empty")
        for dataset in (self.train_set, self.val_set):  # before the run folder exists
            dataset.check(config.data.min_depth, config.data.max_depth)
        warn_shared(self.train_set, self.val_set, "val")
        if len(self.val_set) == 0:
            log.warning("the validation split is empty: no validation, no best.pt")
        self.net = self.model
        if self.world > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.net = torch.nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        self._setup_optimisation()

        self.run_dir = Path(config.output.dir) / config.output.name
        self.epoch = self.step = self.batch_in_epoch = 0
        self.pending_validation = False
        self.best: float | None = None
        self.history: list[dict] = []  # one entry per validation, also in history.json
        self._seconds_before, self._fit_start = 0.0, None  # see train_seconds
        self._loss_sum, self._loss_count = 0.0, 0
        self.writer = None
        self._stop, self._stop_signal = False, signal.SIGINT
        self._first_loss: float | None = None  # of this process: the divergence check's scale
        if config.train.init_from and state is None:
            load_weights(
                self.model,
                load_checkpoint(config.train.init_from)["model"],
                config.train.init_from,
                config,
            )
        if state is not None:
            self._restore(state)
        self.folder = RunFolder(self.run_dir)
        weakref.finalize(self, self.folder.lock.release)  # a Trainer dropped without fit or close
        if self.main:
            self.folder.claim(
                dump_config(self.config), resumed=state is not None, overwrite=overwrite
            )
            if self.resume_changes:
                self.folder.record_resume(self.step, self.epoch, self.resume_changes)
            log.info(
                "run folder: %s  (device %s, %d process(es))", self.run_dir, self.device, self.world
            )

    # ----------------------------------------------------------------- setup

    def _setup_device(self) -> None:
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.device = resolve_device(self.config.train.device)
        self._wait_group = None
        if self.world > 1:
            if self.device.type == "cuda":
                self.device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
                torch.cuda.set_device(self.device)
            if not dist.is_initialized():
                dist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")
            # the other ranks wait out rank 0's validation here (CPU, a day's timeout), not inside
            # the next step's collective, whose timeout is the process group's
            self._wait_group = dist.new_group(backend="gloo", timeout=datetime.timedelta(days=1))
        self.main = self.rank == 0

    def _setup_optimisation(self) -> None:
        t = self.config.train
        # the fused kernel: one pass over each parameter (0.35x the time of the loop on a CPU)
        self.optimizer = torch.optim.Adam(
            self.model.parameters(),
            lr=t.lr,
            weight_decay=t.weight_decay,
            fused=self.device.type in ("cpu", "cuda"),
        )
        self.steps_per_epoch = math.ceil(
            len(EpochSampler(len(self.train_set), 0, 0, self.rank, self.world)) / t.batch_size
        )
        total = max(1, t.epochs * self.steps_per_epoch)
        if t.scheduler == "cosine":
            self.scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(self.optimizer, total)
        else:
            self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda step: 1.0)
        self.amp = bool(t.amp) and self.device.type == "cuda"
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp)
        self.loss_weights = self.config.loss.weights[: len(self.model.output_stages)]
        # train.compile: one graph of the forward pass and the loss a batch shape (dynamic=False:
        # the layers' caches are per batch size), their backward compiled with them
        self._loss_of = self._forward_loss
        if t.compile:
            self._loss_of = torch.compile(self._forward_loss, dynamic=False)
        self._prepared: set[tuple[int, ...]] = set()  # the batch shapes prepare_to_compile saw

    def _resume_state(self, resume: str | Path | dict | None) -> dict | None:
        if resume is None or isinstance(resume, dict):
            return resume
        path = Path(resume)
        return load_checkpoint(
            path / "last.pt" if path.is_dir() else path, map_location=self.device
        )

    def close(self) -> None:
        """Release the run folder (also done when :meth:`fit` returns or raises)."""
        self.folder.lock.release()
        if self.writer is not None:
            self.writer.flush()

    # ----------------------------------------------------------------- state

    @staticmethod
    def _seed(seed: int) -> None:
        random.seed(seed)
        np.random.seed(seed % 2**32)
        torch.manual_seed(seed)

    def state(self) -> dict:
        """Everything a resumed run needs: weights, optimiser, schedule, position, RNGs (plain
        data)."""
        return {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),
            "epoch": self.epoch,
            "step": self.step,
            "batch_in_epoch": self.batch_in_epoch,
            "pending_validation": self.pending_validation,
            "best": self.best,
            "history": self.history,
            "train_seconds": self.train_seconds,
            "loss_since_validation": (float(self._loss_sum), self._loss_count),
            "config": self.config.to_dict(),
            "sphere": sphere_record(self.config),
            "rng": {
                "torch": torch.get_rng_state(),
                "numpy": _numpy_rng_state(),
                "python": random.getstate(),
                "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
            },
        }

    def _restore(self, state: dict) -> None:
        load_weights(self.model, state["model"], "the resumed checkpoint", self.config)
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        if isinstance(self.scheduler, torch.optim.lr_scheduler.CosineAnnealingLR):
            self.scheduler.T_max = max(1, self.config.train.epochs * self.steps_per_epoch)
        self.scaler.load_state_dict(state["scaler"])
        self.epoch, self.step = state["epoch"], state["step"]
        self.batch_in_epoch, self.best = state["batch_in_epoch"], state["best"]
        self.pending_validation = bool(state.get("pending_validation", False))
        self.history = state["history"]
        self._seconds_before = float(state.get("train_seconds", 0.0))  # older checkpoints: 0
        self._loss_sum, self._loss_count = state["loss_since_validation"]
        rng = state["rng"]
        torch.set_rng_state(rng["torch"].cpu())
        _set_numpy_rng_state(rng["numpy"])
        random.setstate(rng["python"])
        if rng["cuda"] is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all([s.cpu() for s in rng["cuda"]])

    def save(self, name: str = "last.pt") -> Path | None:
        """Checkpoint the state into the run folder (rank 0 only); returns the path. ``last.pt``
        comes with its ``config.yaml``."""
        if not self.main:
            return None
        path = save_checkpoint(self.run_dir / name, self.state())
        if name == "last.pt":
            atomic_write_bytes(self.run_dir / "config.yaml", dump_config(self.config).encode())
        return path

    # ----------------------------------------------------------------- loop

    def _loader(self, dataset, sampler=None, shuffle=False) -> DataLoader:
        t, d = self.config.train, self.config.data
        return DataLoader(
            dataset,
            batch_size=t.batch_size,
            sampler=sampler,
            shuffle=shuffle,
            num_workers=d.num_workers,
            persistent_workers=False,
            pin_memory=self.device.type == "cuda",
        )

    def train_step(self, batch: dict) -> Tensor:
        """One optimiser step on ``batch``; returns its loss (a detached 0-dim tensor on the
        device: reading it waits for the device, so the loop reads it only to log)."""
        if not self.model.training:  # after an evaluation (train() walks every module: ~1 ms)
            self.net.train()
        if not self.domain.has_valid_target(batch):  # on the host, before the transfer
            raise ValueError(
                f"no valid depth target in ({self.config.data.min_depth:g}, "
                f"{self.config.data.max_depth:g}] m in the batch of {', '.join(batch['name'])}: "
                "check data.max_depth and these depth files"
            )
        x = self.domain.inputs(batch, self.device)
        targets, masks = self.domain.targets(batch, self.device)
        if self.config.train.compile and tuple(x.shape) not in self._prepared:
            prepare_to_compile(self.model, x)  # the caches the compiled layers read
            self._prepared.add(tuple(x.shape))
        loss = self._loss_of(x, targets, masks)
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        return loss.detach()

    def _forward_loss(self, x: Tensor, targets: list[Tensor], masks: list[Tensor]) -> Tensor:
        """The training loss of inputs ``x`` (what ``train.compile`` compiles)."""
        with self._autocast():
            preds = self.net(x)
        loss_cfg = self.config.loss
        return multi_scale_loss(
            [p.float() for p in preds],
            targets,
            masks,
            self.loss_weights,
            loss_cfg.kind,
            loss_cfg.berhu_c,
        )

    def _autocast(self):
        """The forward pass's precision: float16 autocast (``train.amp``, CUDA), bfloat16
        autocast (``train.precision: bf16``), or plain float32; the weights stay float32."""
        if self.amp:
            return torch.autocast(self.device.type)
        return precision_context(self.device, self.config.train.precision)

    @property
    def train_seconds(self) -> float:
        """Wall seconds spent in :meth:`fit` by this run, over every process that resumed it (kept
        in ``last.pt``; what a ``kill -9`` loses since the last save is not counted)."""
        running = 0.0 if self._fit_start is None else time.perf_counter() - self._fit_start
        return self._seconds_before + running

    def fit(self) -> dict:
        """Train until ``train.epochs`` (or ``train.max_steps`` in this call); returns the last
        validation. Ctrl-C saves the state between steps and raises :class:`TrainingInterrupted`
        (a second Ctrl-C stops at once, without saving)."""
        t = self.config.train
        steps_this_call, result = 0, {}
        self._fit_start = time.perf_counter()
        if self.main and not self.folder.lock.held:  # a second fit() of this trainer
            self.folder.lock.acquire()
        restore = self._catch_interrupts()
        try:
            if self.pending_validation:  # the run stopped before this epoch's validation
                result = self._validate_due()
            while self.epoch < t.epochs:
                self.train_set.set_epoch(self.epoch)
                sampler = EpochSampler(
                    len(self.train_set),
                    self.config.seed,
                    self.epoch,
                    self.rank,
                    self.world,
                    start=self.batch_in_epoch * t.batch_size,
                )
                bar = tqdm(
                    self._loader(self.train_set, sampler),
                    total=self.steps_per_epoch,
                    initial=self.batch_in_epoch,
                    desc=f"epoch {self.epoch + 1}/{t.epochs}",
                    disable=not (self.main and self.progress),
                    dynamic_ncols=True,
                    leave=False,
                )
                try:
                    for batch in bar:
                        loss = self.train_step(batch)
                        self._loss_sum += loss
                        self._loss_count += 1
                        self.step += 1
                        self.batch_in_epoch += 1
                        steps_this_call += 1
                        if self.main and self.step % t.log_every == 0:  # reads the loss: a sync
                            value = float(loss)
                            self._check_divergence(value)
                            bar.set_postfix(loss=f"{value:.4f}", refresh=False)
                            self._log_scalars(
                                {"train/loss": value, "train/lr": self.scheduler.get_last_lr()[0]}
                            )
                        if t.max_steps is not None and steps_this_call >= t.max_steps:
                            self.save()
                            return result
                        if t.save_every_steps and self.step % t.save_every_steps == 0:
                            self.save()  # what a kill -9 can cost is bounded by this many steps
                        self._check_interrupt()
                finally:  # a stop or an error leaves no half-drawn bar
                    bar.close()
                self.epoch += 1
                self.batch_in_epoch = 0
                self.pending_validation = self.epoch % t.val_every == 0 or self.epoch == t.epochs
                self.save()
                if self.pending_validation:
                    result = self._validate_due()
        except _Interrupt:
            raise TrainingInterrupted(self.save(), self.run_dir, self._stop_signal) from None
        finally:
            self._seconds_before, self._fit_start = self.train_seconds, None
            restore()
            self.close()
        return result

    def _check_divergence(self, value: float) -> None:
        if self._first_loss is None:
            self._first_loss = value
        if not math.isfinite(value) or value > DIVERGED_FACTOR * max(self._first_loss, 1e-12):
            raise TrainingDiverged(
                f"training diverged at step {self.step}: loss {value:g} (the run's first logged "
                f"loss was {self._first_loss:g}); lower train.lr (now {self.config.train.lr:g}) "
                f"and resume from the last checkpoint, or start again"
            )

    def _validate_due(self) -> dict:
        result = self.validate()
        self.pending_validation = False
        self.save()
        return result

    def _catch_interrupts(self):
        """Make each of :data:`STOP_SIGNALS` a request checked between steps; returns the function
        that undoes it."""
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        previous = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}

        def request(signum, frame):
            if self._stop:  # a second signal: stop now
                raise KeyboardInterrupt
            self._stop, self._stop_signal = True, signum

        for signum in STOP_SIGNALS:
            signal.signal(signum, request)
        return lambda: [signal.signal(signum, h) for signum, h in previous.items()]

    def _check_interrupt(self) -> None:
        stop = self._stop
        if self.world > 1:  # every rank stops at the same step
            flag = torch.tensor([float(stop)], device=self.device)
            dist.all_reduce(flag, op=dist.ReduceOp.MAX)
            stop = bool(flag.item())
        if stop:
            raise _Interrupt

    def validate(self) -> dict:
        """Rank 0 evaluates the val split; checkpoints ``best.pt`` when ``train.best_metric``
        improves."""
        if not self.main or len(self.val_set) == 0:
            if self.world > 1:
                dist.barrier(group=self._wait_group)
            return {}
        t = self.config.train
        panels: list[np.ndarray] = []

        def keep_panel(sample: dict, pred: np.ndarray) -> None:
            if len(panels) < t.panels:
                panels.append(depth_panel(sample["rgb"].numpy(), sample["gt"].numpy(), [pred]))

        self.model.eval()
        result = evaluate(
            self.model,
            self.domain,
            self._interruptible(self._loader(self.val_set)),
            self.config.data.max_depth,
            self.device,
            limit=t.val_limit,
            on_image=keep_panel,
            min_depth=self.config.data.min_depth,
            precision=t.precision,  # validated as it trains
        )
        metrics = result["equirect"]
        self._log_scalars({f"val/{k}": v for k, v in metrics.items()})
        self._log_scalars({f"val_sphere/{k}": v for k, v in result["sphere"].items()})
        for i, panel in enumerate(panels):
            self._tb().add_image(f"val/panel_{i}", panel, self.step, dataformats="HWC")
        value = metrics.get(t.best_metric)
        better = value is not None and (
            self.best is None
            or (value > self.best if t.best_metric in HIGHER_IS_BETTER else value < self.best)
        )
        if better:
            self.best = value
            self.save("best.pt")
        entry = {
            "epoch": self.epoch,
            "step": self.step,
            "train_loss": float(self._loss_sum) / max(self._loss_count, 1),
            **result,
        }
        self._loss_sum, self._loss_count = 0.0, 0
        self.history.append(entry)
        for name, value, indent in (("val_metrics", entry, 2), ("history", self.history, 1)):
            text = json.dumps(strict_json(value), indent=indent, allow_nan=False)
            atomic_write_bytes(self.run_dir / f"{name}.json", text.encode())
        log.info(
            "epoch %d: val %s", self.epoch, "  ".join(f"{k} {v:.4f}" for k, v in metrics.items())
        )
        if self.world > 1:
            dist.barrier(group=self._wait_group)
        return result

    def _interruptible(self, batches):
        for batch in batches:
            if self._stop:
                raise _Interrupt
            yield batch

    def _tb(self):
        if self.writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.run_dir / "tb"))
        return self.writer

    def _log_scalars(self, values: dict[str, float]) -> None:
        if self.main:
            for key, value in values.items():
                self._tb().add_scalar(key, value, self.step)


class _Interrupt(Exception):
    """Ctrl-C seen at a safe point of :meth:`Trainer.fit`."""


__all__ = [
    "DIVERGED_FACTOR",
    "STOP_SIGNALS",
    "EpochSampler",
    "Trainer",
    "TrainingDiverged",
    "TrainingInterrupted",
]
