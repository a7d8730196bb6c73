"""One training process per run folder: a lock file naming its owner process.

The lock holds the owner's host, pid, boot id and the process's start time (from ``/proc``), and
is created complete in one step (written aside, then hard-linked into place: never seen empty or
half written). A lock is stale when its process is gone: same host, and the machine rebooted
(another boot id), the pid does not run, or the pid now belongs to another process (another
start time: pids are reused). A stale lock is taken over with a log line; a live one is refused
with a message that names the owner.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import tempfile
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


def _read(path: str) -> str | None:
    try:
        with open(path) as fh:
            return fh.read().strip()
    except OSError:
        return None


def boot_id() -> str | None:
    """This boot of the machine (Linux ``/proc/sys/kernel/random/boot_id``); ``None`` elsewhere."""
    return _read("/proc/sys/kernel/random/boot_id")


def process_start(pid: int) -> int | None:
    """When process ``pid`` started, in clock ticks since boot (``/proc/<pid>/stat`` field 22):
    with the boot id, it tells a reused pid from its first owner. ``None`` where unknown."""
    stat = _read(f"/proc/{pid}/stat")
    if stat is None:
        return None
    try:  # the command name (field 2) is in parentheses and may hold spaces
        return int(stat.rsplit(")", 1)[1].split()[19])
    except (IndexError, ValueError):
        return None


def owner_alive(owner: dict, host: str) -> bool:
    """Whether the process a lock names still runs (on this host; another host's is assumed
    alive: it cannot be checked from here)."""
    if owner.get("host") != host:
        return True
    pid = owner.get("pid")
    if not isinstance(pid, int) or isinstance(pid, bool) or not _alive(pid):
        return False
    recorded_boot, recorded_start = owner.get("boot_id"), owner.get("process_start")
    if recorded_boot is not None and boot_id() is not None and recorded_boot != boot_id():
        return False  # the machine rebooted since: every process of then is gone
    start = process_start(pid)
    return recorded_start is None or start is None or start == recorded_start


class RunLock:
    """``<run_dir>/.lock``: created exclusively by :meth:`acquire`, removed by :meth:`release`."""

    def __init__(self, run_dir: str | os.PathLike):
        self.path = Path(run_dir) / LOCK_NAME
        self.held = False

    def owner(self) -> dict | None:
        """The lock file's content (``host``, ``pid``, ``started``, ...); ``None`` if there is
        none, ``{}`` if it cannot be read (treated as stale)."""
        return self._look()[1]

    def _look(self) -> tuple[str | None, dict | None]:
        """One read of the lock file: its text (``None`` if absent or unreadable) and its owner
        (as :meth:`owner`)."""
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return None, None
        except OSError:
            return None, {}
        try:
            return text, json.loads(text)
        except ValueError:
            return text, {}

    def acquire(self) -> None:
        """Take the lock, or raise :class:`RunLockedError` naming the process that holds it."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.is_dir():
            raise RunLockedError(f"{self.path} is a folder, not a lock file: remove it")
        me = {
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "started": time.time(),
            "boot_id": boot_id(),
            "process_start": process_start(os.getpid()),
        }
        for _ in range(2):
            if self._create(json.dumps(me)):
                self.held = True
                return
            seen, owner = self._look()
            if owner is None:
                continue  # released meanwhile: try again
            if owner and owner_alive(owner, me["host"]):
                if owner.get("host") != me["host"]:
                    raise RunLockedError(
                        f"run folder {self.path.parent} is locked by process {owner.get('pid')} on "
                        f"host {owner.get('host')}; if that run is gone, delete {self.path}"
                    )
                raise RunLockedError(
                    f"run folder {self.path.parent} is in use by process {owner['pid']} on "
                    f"{owner['host']} (since {time.ctime(owner.get('started', 0))}): wait for it, "
                    "or train into another output.name"
                )
            log.warning("removing the stale lock %s (%s)", self.path, owner or "unreadable")
            if self._look()[0] == seen:  # still the lock judged stale, not a new owner's
                self.path.unlink(missing_ok=True)
        raise RunLockedError(f"could not take the lock {self.path}")

    def _create(self, content: str) -> bool:
        """Put a complete lock file in place if there is none (write aside, hard-link: atomic)."""
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f"{LOCK_NAME}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as fh:
                fh.write(content)
            os.link(tmp, self.path)
        except FileExistsError:
            return False
        except OSError:  # a file system without hard links: exclusive creation, then the content
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                return False
            with os.fdopen(fd, "w") as fh:
                fh.write(content)
        finally:
            os.unlink(tmp)
        return True

    def release(self) -> None:
        """Remove the lock if this object holds it."""
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False


__all__ = ["LOCK_NAME", "RunLock", "RunLockedError", "boot_id", "owner_alive", "process_start"]
