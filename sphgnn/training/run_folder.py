"""A run's folder: what a run writes there, its lock, and how a run claims it.

A folder that holds a run (``last.pt`` or ``best.pt``) is continued with ``resume`` or started
again with ``overwrite``, never replaced silently; ``overwrite`` removes what a run writes
(:data:`RUN_FILES`) and names what it keeps.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

from .._io import atomic_write_bytes
from ..runtime import ConfigError
from .lock import LOCK_NAME, RunLock

log = logging.getLogger(__name__)

RUN_FILES = (
    "last.pt",
    "best.pt",
    "config.yaml",
    "val_metrics.json",
    "history.json",
    "resumes.json",
    "tb",
    "eval_train",
    "eval_val",
    "eval_test",
)
"""What a run writes into its folder, with evaluate's default output folders (``overwrite``
removes them: they describe the run replaced); anything else in the folder is kept."""


class RunFolder:
    """``output.dir / output.name``: claimed by one training process at a time (:class:`RunLock`).

    Args:
        path: the run folder (created by :meth:`claim`).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.lock = RunLock(self.path)

    def held_run(self) -> list[str]:
        """The checkpoints of a run already in the folder (``last.pt``, ``best.pt``)."""
        return [n for n in ("last.pt", "best.pt") if (self.path / n).exists()]

    def claim(self, config_text: str, resumed: bool, overwrite: bool) -> None:
        """Lock the folder, refuse to replace a run in it unless ``overwrite`` (then remove it,
        saying what goes and what stays), clear temporaries left by a kill, and write the run's
        ``config.yaml``. The lock is released again if any of it fails."""
        self.lock.acquire()
        try:
            held = self.held_run()
            if held and not resumed:
                if not overwrite:
                    raise ConfigError(
                        f"run folder {self.path} already holds a run ({', '.join(held)}): "
                        "continue it with --resume, start it again with --overwrite, or choose "
                        "another output.name"
                    )
                self._remove_run()
            for tmp in self.path.glob(".*.tmp"):  # left by a kill during an atomic write
                log.info("removing the stale temporary %s", tmp)
                tmp.unlink()
            atomic_write_bytes(self.path / "config.yaml", config_text.encode())
        except BaseException:
            self.lock.release()
            raise

    def _remove_run(self) -> None:
        removed = [n for n in RUN_FILES if (self.path / n).exists()]
        log.warning(
            "--overwrite: removing the earlier run in %s (%s)", self.path, ", ".join(removed)
        )
        for name in removed:
            target = self.path / name
            if target.is_dir():
                shutil.rmtree(target)
            else:
                target.unlink()
        kept = sorted(p.name for p in self.path.iterdir() if p.name != LOCK_NAME)
        kept = [n for n in kept if not n.endswith(".tmp")]
        if kept:
            log.warning("--overwrite: kept what no run writes: %s", ", ".join(kept))

    def record_resume(self, step: int, epoch: int, changes: dict) -> None:
        """Append a resume that changed ``changes`` (``{key: (old, new)}``) to ``resumes.json``."""
        path = self.path / "resumes.json"
        entries = json.loads(path.read_text()) if path.is_file() else []
        entries.append(
            {"step": step, "epoch": epoch, "changed": {k: list(v) for k, v in changes.items()}}
        )
        atomic_write_bytes(path, json.dumps(entries, indent=1).encode())
        log.info(
            "resumed with changes: %s",
            ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in changes.items()),
        )


__all__ = ["RUN_FILES", "RunFolder"]
