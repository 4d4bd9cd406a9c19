"""What makes a step's output reusable: the config that made it, as a key.

A step that writes into a folder (training, search, evaluation) marks it finished, last and
atomically, with ``step.json``: the step's name, the key of its config and what it returned.
A later call with the same key returns that record instead of redoing the work; a folder that
holds another configuration's finished run is refused, or cleared where the caller owns it.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from deepksoc._atomic import atomic_write
from deepksoc.errors import ConfigError

MARKER = "step.json"
# settings no step's result depends on beyond rounding, left out of every key
HOW_NOT_WHAT = ("threads", "overwrite")


def config_key(cfg: DictConfig, ignore=()) -> str:
    """sha256 of the resolved config (Hydra's own node, :data:`HOW_NOT_WHAT` and the dotted
    keys ``ignore`` left out: settings that change how a run looks, not what it computes)."""
    plain = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    plain.pop("hydra", None)
    for dotted in (*HOW_NOT_WHAT, *ignore):
        *path, last = dotted.split(".")
        node = plain
        for part in path:
            node = node.get(part, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node.pop(last, None)
    return hashlib.sha256(json.dumps(plain, sort_keys=True, default=str).encode()).hexdigest()


def finished(folder: Path, step: str, key: str, *, replace: bool, outputs=()) -> dict | None:
    """The record of ``step`` finished in ``folder`` with config ``key``, or None when there is
    none. A finished run of another config is refused (ConfigError), or, with ``replace``, its
    marker and ``outputs`` (names in ``folder``) removed so that the step starts afresh."""
    marker = Path(folder) / MARKER
    if not marker.is_file():
        return None
    record = json.loads(marker.read_text())
    if record.get("step") == step and record.get("key") == key:
        return record["result"]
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


def mark(folder: Path, step: str, key: str, result: dict[str, Any]) -> None:
    """Record ``step`` finished in ``folder`` (JSON-able ``result``), atomically and last."""
    text = json.dumps({"step": step, "key": key, "result": result}, indent=1, default=str)
    atomic_write(Path(folder) / MARKER, lambda fh: fh.write(text), "w")
