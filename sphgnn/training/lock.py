"""One training process per run folder: a lock file holding the owner's host and pid.

A lock whose process is gone (same host, pid not running) is stale: it is taken over with a log
line. A live one is refused with a message that names the owner.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import time
from pathlib import Path

log = logging.getLogger(__name__)

LOCK_NAME = ".lock"


class RunLockedError(RuntimeError):
    """Another live process trains into the same run folder."""

    exit_code = 2  # the command line's: this folder cannot be used now


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


class RunLock:
    """``<run_dir>/.lock``: created exclusively by :meth:`acquire`, removed by :meth:`release`."""

    def __init__(self, run_dir: str | os.PathLike):
        self.path = Path(run_dir) / LOCK_NAME
        self.held = False

    def owner(self) -> dict | None:
        """The lock file's content (``host``, ``pid``, ``started``); ``None`` if there is none."""
        try:
            return json.loads(self.path.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return {}  # unreadable: treated as stale

    def acquire(self) -> None:
        """Take the lock, or raise :class:`RunLockedError` naming the process that holds it."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = {"host": socket.gethostname(), "pid": os.getpid(), "started": time.time()}
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = self.owner() or {}
                same_host = owner.get("host") == me["host"]
                if same_host and isinstance(owner.get("pid"), int) and _alive(owner["pid"]):
                    raise RunLockedError(
                        f"run folder {self.path.parent} is in use by process {owner['pid']} on "
                        f"{owner['host']} (since {time.ctime(owner.get('started', 0))}): wait for "
                        "it, or train into another output.name"
                    ) from None
                if owner and not same_host:
                    raise RunLockedError(
                        f"run folder {self.path.parent} is locked by process {owner.get('pid')} on "
                        f"host {owner.get('host')}; if that run is gone, delete {self.path}"
                    ) from None
                log.warning("removing the stale lock %s (%s)", self.path, owner or "unreadable")
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as fh:
                json.dump(me, fh)
            self.held = True
            return
        raise RunLockedError(f"could not take the lock {self.path}")

    def release(self) -> None:
        """Remove the lock if this object holds it."""
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False


__all__ = ["LOCK_NAME", "RunLock", "RunLockedError"]
