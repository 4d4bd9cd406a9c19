"""The one cache every step and the benchmark use: a result is reused only by a run that would
compute it again from the same things.

A result's **key** (:func:`key`) is the sha256 of everything it depends on: the step, its
settings (the resolved config, less :data:`HOW_NOT_WHAT` and what a step names as how-not-what),
the contents of the files it reads (:func:`digest`), and the versions of the code that computes
it (:data:`VERSIONS`). It is stored with the result, written last and atomically:

* in the file's own metadata, for a result that is one file (a dataset, a model, a gain, a
  saved evaluation): :func:`recorded` reads it back;
* in ``step.json``, for a step that writes a folder (training, the policy search, an
  evaluation's folder): :func:`finished` and :func:`mark`.

A stored key that differs is a result of something else: recomputed (a file), or refused where
the caller does not own the folder (or cleared where it does). A file that records no key was
written by a deepksoc that did not keep one, and is recomputed too.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from deepksoc import __version__
from deepksoc._atomic import atomic_write
from deepksoc.errors import ConfigError
from deepksoc.streams import DRAWS

MARKER = "step.json"
# settings no step's result depends on beyond rounding, left out of every key
HOW_NOT_WHAT = ("threads", "overwrite")
# What a result depends on besides its settings and inputs: the code that computed it. NUMERICS
# counts the changes to deepksoc that change results (another arithmetic) and DRAWS the
# closed loops' noise (:mod:`deepksoc.streams`); a change that moves any number bumps one, and
# every result made before is recomputed rather than reused. 2: adp's grid least squares solved
# sparse (its fits' θ move by rounding, and an input the lookahead chooses on them with it).
# 3: belief iLQG's DDP curvature at two points a pair (its closed loops move by ~10⁻⁵), and the
# scheduled read-outs' Riccati warm start only where at most 3 coordinates are solved (their
# gains move by rounding). 4: adp's grid values interpolated one axis at a time, their cells
# found by bins (its fits and its lookahead's choices move by rounding).
NUMERICS = 4
VERSIONS = {"deepksoc": __version__, "numerics": NUMERICS, "draws": DRAWS,
            "torch": torch.__version__, "numpy": np.__version__}
KEY = "cache_key"  # the entry of a file's metadata that holds its key


def plain(settings) -> Any:
    """Settings as JSON-able plain data (a config node resolved, Enums as their names)."""
    if isinstance(settings, DictConfig) or OmegaConf.is_config(settings):
        return OmegaConf.to_container(settings, resolve=True, enum_to_str=True)
    return settings


def _without(settings: dict, dotted_keys: Iterable[str]) -> dict:
    for dotted in dotted_keys:
        *path, last = dotted.split(".")
        node = settings
        for part in path:
            node = node.get(part, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node.pop(last, None)
    return settings


_DIGESTS: dict[tuple, str] = {}


def digest(path: str | os.PathLike) -> str:
    """sha256 of a file's content (``-`` for a path with no file), remembered per (path,
    size, modification time) for the process."""
    path = Path(path)
    if not path.is_file():
        return "-"
    stat = path.stat()
    memo = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if memo not in _DIGESTS:
        h = hashlib.sha256()
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
        _DIGESTS[memo] = h.hexdigest()
    return _DIGESTS[memo]


def key(step: str, settings, *, inputs: Mapping[str, Any] | None = None,
        ignore: Iterable[str] = ()) -> str:
    """The key of ``step``'s result: sha256 of the step, its ``settings`` (a config node or
    plain data; Hydra's own node, :data:`HOW_NOT_WHAT` and the dotted keys ``ignore`` left out),
    its ``inputs`` ({name: a file's :func:`digest`, or a content checksum the input records})
    and :data:`VERSIONS`."""
    settings = json.loads(json.dumps(plain(settings), default=str))  # a copy, JSON's types
    if isinstance(settings, dict):
        settings.pop("hydra", None)
        settings = _without(settings, (*HOW_NOT_WHAT, *ignore))
    body = {"step": step, "settings": settings, "inputs": dict(inputs or {}),
            "versions": VERSIONS}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()


def recorded(meta: Mapping | None) -> str | None:
    """The key a file's metadata records (None: none, a file of an older deepksoc)."""
    return None if not meta else meta.get(KEY)


# -- folders --------------------------------------------------------------------------------

def finished(folder: Path, step: str, key: str, *, replace: bool, outputs=(),
             older: Iterable[str] = ()) -> dict | None:
    """The record of ``step`` finished in ``folder`` with config ``key``, or None when there is
    none. A finished run of another config is refused (ConfigError), or, with ``replace``, its
    marker and ``outputs`` (names in ``folder``) removed so that the step starts afresh.
    ``older``: keys an older deepksoc gave the same result; a marker of one is rewritten under
    ``key``."""
    marker = Path(folder) / MARKER
    if not marker.is_file():
        return None
    record = json.loads(marker.read_text())
    if record.get("step") == step and (record.get("key") in older or (
            record.get("key") == key and "inside" not in record)):
        # an older marker, rewritten: under ``key``, its absolute paths into the folder (the
        # only paths an older marker holds) made relative by mark
        mark(folder, step, key, {k: (Path(v) if isinstance(v, str) and os.path.isabs(v) else v)
                                 for k, v in record["result"].items()})
        record = json.loads(marker.read_text())
    if record.get("step") == step and record.get("key") == key:
        return located(folder, record)
    if not replace:
        raise ConfigError(f"{folder}: holds a finished {record.get('step')} run of another "
                          f"configuration; choose another folder (hydra.run.dir=... / out_dir=...), "
                          f"remove it, or set overwrite=true to replace it")
    for name in (MARKER, *outputs):
        path = Path(folder) / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)
    return None


def finished_exactly(folder: Path, step: str, key: str) -> dict | None:
    """:func:`finished`'s record where ``folder``'s marker is of exactly this run in the
    current form; None otherwise — never refusing, replacing or rewriting a marker (another
    run's, an older form: :func:`finished` does those)."""
    try:
        record = json.loads((Path(folder) / MARKER).read_text())
    except (OSError, ValueError):
        return None
    if not (isinstance(record, dict) and record.get("step") == step
            and record.get("key") == key and "inside" in record):
        return None
    return located(folder, record)


def mark(folder: Path, step: str, key: str, result: dict[str, Any]) -> None:
    """Record ``step`` finished in ``folder`` (JSON-able ``result``), atomically and last; its
    paths (``os.PathLike`` values) inside ``folder`` relative to it (:func:`finished` joins
    them to the folder it reads)."""
    result, inside = dict(result), []
    for name, value in result.items():
        if isinstance(value, os.PathLike):
            relative = _relative(Path(value), Path(folder))
            if relative is not None:
                result[name] = relative
                inside.append(name)
    text = json.dumps({"step": step, "key": key, "result": result, "inside": inside}, indent=1,
                      default=str)
    atomic_write(Path(folder) / MARKER, lambda fh: fh.write(text), "w")


def result(folder: Path) -> dict:
    """The result ``folder``'s marker records, whatever its key ({} where none)."""
    marker = Path(folder) / MARKER
    return located(folder, json.loads(marker.read_text())) if marker.is_file() else {}


def located(folder: Path, record: dict) -> dict:
    """A marker's result with the folder's own files (recorded relative to it) joined to
    ``folder``: a moved or copied folder's result names its files where they now are."""
    return {k: (str(Path(folder) / v) if k in record.get("inside", ()) else v)
            for k, v in record.get("result", {}).items()}


def _relative(path: Path, folder: Path) -> str | None:
    """``path`` relative to ``folder`` (POSIX form), or None where it lies outside it."""
    try:
        return path.resolve().relative_to(folder.resolve()).as_posix()
    except ValueError:
        return None
