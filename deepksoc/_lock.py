"""One run at a time per output: a folder (or a single output file) is locked while a step
writes into it, so that a second run into the same place is refused instead of both "succeeding"
and one result set being lost.

The lock is the kernel's advisory lock (``flock``) on a hidden file, ``.deepksoc.lock`` in a
folder or ``.<name>.lock`` beside a file, which records the holder (pid, host, command, start).
The kernel releases it when its process ends in any way, ``kill -9`` included, so a lock left by
a killed run is recognised as stale and taken over: nothing needs deleting by hand. Within one
process the lock is re-entrant (the demo's steps write inside folders it holds).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from deepksoc.errors import FolderInUseError

log = logging.getLogger("deepksoc.lock")

_held: dict[Path, int] = {}  # lock file -> depth, of this process


def lock_path(target: str | os.PathLike, *, folder: bool) -> Path:
    target = Path(target).absolute()
    return target / ".deepksoc.lock" if folder else target.with_name(f".{target.name}.lock")


@contextlib.contextmanager
def held(target: str | os.PathLike, step: str, *, folder: bool = True) -> Iterator[Path]:
    """Hold the lock of ``target`` (a folder, or one file with ``folder=False``) for the block;
    :class:`~deepksoc.errors.FolderInUseError` naming the holder if another process has it."""
    path = lock_path(target, folder=folder)
    if path in _held:
        _held[path] += 1
        try:
            yield path
        finally:
            _held[path] -= 1
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fh = _acquire(path, target, step, "folder" if folder else "file")
    _held[path] = 1
    try:
        yield path
    finally:
        del _held[path]
        with contextlib.suppress(FileNotFoundError):
            path.unlink()  # while still holding it: a waiting opener re-checks the inode
        fh.close()


def refuse_if_held(target: str | os.PathLike, step: str) -> None:
    """:class:`~deepksoc.errors.FolderInUseError` now if another process holds the folder
    ``target``'s lock (for a command line, before Hydra writes its record into that folder)."""
    path = lock_path(target, folder=True)
    if path in _held or not path.is_file():
        return
    try:
        fh = open(path)
    except FileNotFoundError:
        return
    with fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            raise _in_use(step, target, "folder", fh.read()) from None


def _in_use(step: str, target, what: str, record: str) -> FolderInUseError:
    return FolderInUseError(
        f"{step}: the {what} {target} is being written by another run ({_describe(record)}): "
        f"wait for it to finish, or write elsewhere (out_dir=..., out=...); a run that ended, "
        f"even by kill -9, releases it by itself")


def _acquire(path: Path, target, step: str, what: str):
    while True:
        fh = open(path, "a+")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            record = fh.read()
            fh.close()
            raise _in_use(step, target, what, record) from None
        try:
            same = os.fstat(fh.fileno()).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # the holder removed the file as we opened it: lock the new one
            fh.close()
            continue
        fh.seek(0)
        left = fh.read().strip()
        if left:
            log.info("%s: the lock of %s was left by a run that ended (%s); taking it over",
                     step, target, _describe(left))
        fh.seek(0)
        fh.truncate()
        fh.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                             "command": " ".join(sys.argv),
                             "since": time.strftime("%Y-%m-%d %H:%M:%S")}))
        fh.flush()
        return fh


def _describe(text: str) -> str:
    try:
        h = json.loads(text)
        return f"pid {h['pid']} on {h['host']} since {h['since']}: {h['command']}"
    except (ValueError, KeyError, TypeError):
        return "a run that recorded no details"
