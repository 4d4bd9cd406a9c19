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


def compose(config_name: str, overrides=()) -> DictConfig:
    """Compose ``conf/<config_name>.yaml`` with command-line style overrides, as the CLI does.

    A mistyped key, an ill-typed value or an unknown group option raises :class:`ConfigError`
    carrying Hydra's message, which names the key (Hydra's own exceptions are chained).
    """
    from hydra import compose as _compose
    from hydra import initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from deepksoc.cli import schemas

    schemas.register()
    try:
        with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
            return _compose(config_name=config_name, overrides=list(overrides))
    except (HydraException, OmegaConfBaseException) as exc:
        cause = exc.__cause__ if exc.__cause__ is not None else exc
        detail = str(exc) if cause is exc else f"{exc} ({cause})"
        raise ConfigError(f"{config_name}: {detail}") from exc


def require_complete(cfg: DictConfig, command: str) -> None:
    """Refuse a config with mandatory values (``???``) left unset, naming every one."""
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        raise ConfigError(
            f"{command}: required value(s) not set: {', '.join(missing)}; give them on the "
            f"command line, e.g. python -m {command} {missing[0]}=..."
        )
