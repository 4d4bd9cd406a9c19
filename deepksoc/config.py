"""Where the Hydra configs live and how objects are built from them."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from deepksoc.errors import ConfigError

_ENV = "DEEPKSOC_CONFIG_DIR"


def config_dir() -> Path:
    """The ``conf/`` folder: ``$DEEPKSOC_CONFIG_DIR`` if set, else the repository's."""
    path = Path(os.environ.get(_ENV, Path(__file__).resolve().parents[1] / "conf"))
    if not (path / "system").is_dir():
        raise ConfigError(
            f"config folder {path} has no system/ group; install deepksoc from its repository "
            f"(pip install -e .) or set {_ENV} to a folder holding deepksoc's conf/"
        )
    return path


def instantiate(cfg: DictConfig | dict, what: str, **kwargs: Any) -> Any:
    """``hydra.utils.instantiate`` that names the config group when construction fails."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate as _instantiate

    from deepksoc.errors import DeepKSOCError

    if isinstance(cfg, dict):
        cfg = OmegaConf.create(cfg)
    if "_target_" not in cfg:
        raise ConfigError(f"{what}: config has no _target_ (the class to build)")
    try:
        return _instantiate(cfg, **kwargs)
    except InstantiationException as exc:
        cause = exc.__cause__
        if isinstance(cause, DeepKSOCError):
            raise cause from None
        raise ConfigError(f"{what}: cannot build {cfg._target_}: {cause or exc}") from exc


def plain(value: Any) -> Any:
    """An OmegaConf node as plain Python (lists, dicts); anything else unchanged."""
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value
