"""The training loop: Adam, multi-scale loss, validation, TensorBoard, atomic checkpoints, exact
resume, DDP.

Distributed training uses PyTorch's own engine: launched by ``torchrun --nproc_per_node N``, each
process trains on its shard of every epoch (DistributedDataParallel, gloo on CPU, NCCL on GPUs);
rank 0 validates, logs and writes checkpoints.

A run lives in ``<output.dir>/<output.name>/``: ``config.yaml`` (resolved), ``last.pt`` and
``best.pt``, ``val_metrics.json`` (the last validation), ``history.json`` (every validation with
the mean training loss since the one before) and ``tb/`` (TensorBoard). ``resume`` continues exactly
where
``last.pt`` stopped: weights, optimizer, scheduler, epoch, position inside the epoch and RNG states;
the data order and the augmentations depend only on (seed, epoch, index).
"""

from __future__ import annotations

import json
import logging
import math
import os
import random
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Sampler
from tqdm import tqdm

from .._io import atomic_write_bytes
from ..losses import multi_scale_loss
from ..metrics import HIGHER_IS_BETTER
from ..visualize import depth_panel
from .build import build_dataset, build_model, build_to_sphere, resolve_device
from .checkpoint import load_checkpoint, save_checkpoint
from .config import Config, ConfigError, dump_config
from .domains import build_domain
from .evaluation import evaluate

log = logging.getLogger(__name__)
"""Run folder and validation lines at INFO (the scripts show them; a library user opts in)."""


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during :meth:`Trainer.fit`: the state was saved to ``checkpoint`` first; resume from
    ``run_dir``."""

    def __init__(self, checkpoint: Path | None, run_dir: Path):
        super().__init__(f"interrupted: saved {checkpoint}; continue with --resume {run_dir}")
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
            with :func:`~sphgnn.training.load_checkpoint`.
        progress: show a progress bar per epoch (tqdm, on stderr).
    """

    def __init__(
        self, config: Config, resume: str | Path | dict | None = None, progress: bool = True
    ):
        if not isinstance(config, Config):
            raise TypeError(
                f"config must be a sphgnn Config (load_config), got {type(config).__name__}"
            )
        self.config = config.validate()
        self.progress = progress
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        t = config.train
        self.device = resolve_device(t.device)
        if self.world > 1:
            if self.device.type == "cuda":
                self.device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
                torch.cuda.set_device(self.device)
            if not dist.is_initialized():
                dist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")
        self.main = self.rank == 0
        self._seed(config.seed)

        self.model = build_model(config).to(self.device)
        self.to_sphere = build_to_sphere(config, self.model)
        self.domain = build_domain(config, self.model)
        self.train_set = build_dataset(config, "train", self.to_sphere)
        self.val_set = build_dataset(config, "val", self.to_sphere)
        if len(self.train_set) == 0:
            raise ConfigError("the training split is empty")
        self.net = self.model
        if self.world > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.net = torch.nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        self.optimizer = torch.optim.Adam(
            self.model.parameters(), lr=t.lr, weight_decay=t.weight_decay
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
        self.loss_weights = config.loss.weights[: len(self.model.output_stages)]

        self.run_dir = Path(config.output.dir) / config.output.name
        self.epoch = self.step = self.batch_in_epoch = 0
        self.best: float | None = None
        self.history: list[dict] = []  # one entry per validation, also in history.json
        self._loss_sum, self._loss_count = 0.0, 0
        self.writer = None
        if t.init_from:
            self.model.load_state_dict(load_checkpoint(t.init_from)["model"])
        if resume is not None:
            self._restore(resume)
        if self.main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(self.run_dir / "config.yaml", dump_config(config).encode())
            log.info(
                "run folder: %s  (device %s, %d process(es))", self.run_dir, self.device, self.world
            )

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
            "best": self.best,
            "history": self.history,
            "loss_since_validation": (self._loss_sum, self._loss_count),
            "config": self.config.to_dict(),
            "rng": {
                "torch": torch.get_rng_state(),
                "numpy": _numpy_rng_state(),
                "python": random.getstate(),
                "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
            },
        }

    def _restore(self, resume: str | Path | dict) -> None:
        if isinstance(resume, dict):
            state = resume
        else:
            path = Path(resume)
            state = load_checkpoint(
                path / "last.pt" if path.is_dir() else path, map_location=self.device
            )
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.scaler.load_state_dict(state["scaler"])
        self.epoch, self.step = state["epoch"], state["step"]
        self.batch_in_epoch, self.best = state["batch_in_epoch"], state["best"]
        self.history = state["history"]
        self._loss_sum, self._loss_count = state["loss_since_validation"]
        rng = state["rng"]
        torch.set_rng_state(rng["torch"].cpu())
        _set_numpy_rng_state(rng["numpy"])
        random.setstate(rng["python"])
        if rng["cuda"] is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all([s.cpu() for s in rng["cuda"]])

    def save(self, name: str = "last.pt") -> Path | None:
        """Checkpoint the state into the run folder (rank 0 only); returns the path."""
        if not self.main:
            return None
        return save_checkpoint(self.run_dir / name, self.state())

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

    def train_step(self, batch: dict) -> float:
        """One optimiser step on ``batch``; returns its loss."""
        self.net.train()
        x = self.domain.inputs(batch, self.device)
        targets, masks = self.domain.targets(batch, self.device)
        with torch.autocast(self.device.type, enabled=self.amp):
            preds = self.net(x)
        loss_cfg = self.config.loss
        loss = multi_scale_loss(
            [p.float() for p in preds],
            targets,
            masks,
            self.loss_weights,
            loss_cfg.kind,
            loss_cfg.berhu_c,
        )
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        return float(loss.detach())

    def fit(self) -> dict:
        """Train until ``train.epochs`` (or ``train.max_steps`` in this call); returns the last
        validation."""
        t = self.config.train
        steps_this_call, result = 0, {}
        try:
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
                for batch in bar:
                    loss = self.train_step(batch)
                    self._loss_sum += loss
                    self._loss_count += 1
                    self.step += 1
                    self.batch_in_epoch += 1
                    steps_this_call += 1
                    if self.main:
                        bar.set_postfix(loss=f"{loss:.4f}", refresh=False)
                        if self.step % t.log_every == 0:
                            self._log_scalars(
                                {"train/loss": loss, "train/lr": self.scheduler.get_last_lr()[0]}
                            )
                    if t.max_steps is not None and steps_this_call >= t.max_steps:
                        self.save()
                        return result
                bar.close()
                self.epoch += 1
                self.batch_in_epoch = 0
                if self.epoch % t.val_every == 0 or self.epoch == t.epochs:
                    result = self.validate()
                self.save()
        except KeyboardInterrupt:
            raise TrainingInterrupted(self.save(), self.run_dir) from None
        finally:
            if self.writer is not None:
                self.writer.flush()
        return result

    def validate(self) -> dict:
        """Rank 0 evaluates the val split; checkpoints ``best.pt`` when ``train.best_metric``
        improves."""
        if self.world > 1:
            dist.barrier()
        if not self.main or len(self.val_set) == 0:
            return {}
        t = self.config.train
        panels: list[np.ndarray] = []

        def keep_panel(sample: dict, pred: np.ndarray) -> None:
            if len(panels) < t.panels:
                panels.append(depth_panel(sample["rgb"].numpy(), sample["gt"].numpy(), [pred]))

        self.model.eval()
        result = evaluate(
            self.domain,
            self._loader(self.val_set),
            self.config.data.max_depth,
            self.device,
            limit=t.val_limit,
            on_image=keep_panel,
            min_depth=self.config.data.min_depth,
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
            "train_loss": self._loss_sum / max(self._loss_count, 1),
            **result,
        }
        self._loss_sum, self._loss_count = 0.0, 0
        self.history.append(entry)
        atomic_write_bytes(self.run_dir / "val_metrics.json", json.dumps(entry, indent=2).encode())
        atomic_write_bytes(
            self.run_dir / "history.json", json.dumps(self.history, indent=1).encode()
        )
        log.info(
            "epoch %d: val %s", self.epoch, "  ".join(f"{k} {v:.4f}" for k, v in metrics.items())
        )
        return result

    def _tb(self):
        if self.writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.run_dir / "tb"))
        return self.writer

    def _log_scalars(self, values: dict[str, float]) -> None:
        if self.main:
            for key, value in values.items():
                self._tb().add_scalar(key, value, self.step)


__all__ = ["EpochSampler", "Trainer", "TrainingInterrupted"]
