"""Atomic file writes: a reader sees the old file, the complete new one, or none — never half."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

from deepksoc._faults import checkpoint


def atomic_write(path: str | os.PathLike, write: Callable[[IO], None], mode: str = "wb") -> Path:
    """Call ``write(fh)`` on a temporary file beside ``path``, fsync it, rename it into place.

    A process killed at any point leaves at most a hidden ``.<name>.*.part`` file, which no
    loader accepts as the target.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        # mkstemp creates 0600; give the file the permissions a plain open() would (umask)
        os.chmod(tmp, 0o666 & ~_umask())
        with os.fdopen(fd, mode) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        checkpoint(f"write:{path.name}")  # a test's kill point: the file written, not renamed
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def is_partial(path: str | os.PathLike) -> bool:
    """Whether ``path`` is the temporary file of a write that never finished (its name is
    ``.<target>.*.part``): loaders refuse it even when its content happens to be complete."""
    name = Path(path).name
    return name.startswith(".") and name.endswith(".part")


def readable(path: str | os.PathLike, what: str, error: type[Exception], hint: str = "") -> Path:
    """``path`` as a Path if it is a complete file; else ``error`` saying it is missing (with
    ``hint``, e.g. the command that makes one) or the leftover of an interrupted write."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: no such {what} file{f' ({hint})' if hint else ''}")
    if is_partial(path):
        raise error(f"{path}: the temporary file of an interrupted write, not a {what} file; "
                    f"rerun the step that writes it")
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(folder: Path) -> None:
    """Make the rename itself durable (best effort: not every filesystem allows it)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
