"""File helpers: atomic writes (a file complete or not at all; a set of files all or none), the
check that an output can be written before the work that produces it, and what stands at an
input's path when it is not a regular file."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual permissions
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_files(files: dict[str | os.PathLike, bytes]) -> list[Path]:
    """Write several files all or none: every one goes to a temporary file in its folder first
    (a failure there, e.g. a full disk, removes them and leaves every target as it was); then
    each is renamed over its target."""
    staged: list[tuple[str, Path]] = []
    try:
        for path, data in files.items():
            path = Path(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            staged.append((tmp, path))
            os.chmod(tmp, 0o666 & ~_umask())
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
    except BaseException:
        for tmp, _ in staged:
            if os.path.exists(tmp):
                os.unlink(tmp)
        raise
    for tmp, path in staged:
        os.replace(tmp, path)
    return [path for _, path in staged]


def check_regular_file(path: Path, what: str, label: str = "") -> None:
    """Raise unless ``path`` is a regular file, saying what is there instead: a folder or a
    device, pipe or socket (``ValueError``), a broken symbolic link or nothing
    (``FileNotFoundError``). ``what`` names the file expected (``"an image"``); ``label``
    prefixes the path in the message (``"checkpoint "``)."""
    shown = f"{label}{path}"
    if path.is_dir():
        raise ValueError(f"{shown} is a folder, not {what}")
    if not path.exists():
        if os.path.lexists(path):
            raise FileNotFoundError(f"{shown} is a broken symbolic link (or a loop of them)")
        raise FileNotFoundError(f"{shown} not found")
    if not path.is_file():
        raise ValueError(f"{shown} is not a regular file (a device, pipe or socket), not {what}")


def real_path(path: str | os.PathLike) -> str:
    """The real path of ``path`` (links followed); its absolute path where links loop or break:
    the identity of a file named twice or through a link."""
    try:
        return str(Path(path).resolve(strict=True))
    except (OSError, RuntimeError):
        return os.path.abspath(path)


def check_writable(path: str | os.PathLike, folder: bool = False, name: str = "output") -> Path:
    """Raise ``ValueError`` naming ``name`` and ``path`` unless a file can be written at ``path``
    (with ``folder``: inside the folder ``path``), before the work that would produce it.

    Catches an existing folder where the file goes (or a file where the folder goes), a parent
    that is a file, and a read-only or full place, by creating and removing a probe file in the
    nearest existing folder; creates nothing that stays.
    """
    path = Path(path)
    if not folder and path.is_dir():
        raise ValueError(f"{name} {path} is a folder; expected the path of a file")
    if folder and path.exists() and not path.is_dir():
        raise ValueError(f"{name} {path} exists and is not a folder")
    existing = path if folder else path.parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"{name} {path}: {existing} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(dir=existing, prefix=".write-check.")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{name} {path} cannot be written: {exc.strerror or exc}") from None
    return path
