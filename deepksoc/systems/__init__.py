"""Plants, chosen by name from ``conf/system/<name>.yaml``.

Adding a system is writing a :class:`System` subclass and a YAML file whose
``_target_`` names it; :func:`make` and every Hydra entry point find it there.
"""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, OmegaConf

from deepksoc.config import config_dir, instantiate
from deepksoc.errors import ConfigError, UnknownNameError
from deepksoc.systems.base import System
from deepksoc.systems.light_dark import LightDarkSystem
from deepksoc.systems.linear import LinearSystem
from deepksoc.systems.paper import PaperSystem
from deepksoc.systems.recorded import check as check_recorded
from deepksoc.systems.unknown_gain import UnknownGainSystem

__all__ = ["System", "PaperSystem", "LinearSystem", "LightDarkSystem", "UnknownGainSystem",
           "make", "from_node", "available",
           "check_recorded"]


def available() -> list[str]:
    """Names of the registered systems (the YAML files in ``conf/system``)."""
    return sorted(p.stem for p in (config_dir() / "system").glob("*.yaml"))


def make(name: str, **overrides: Any) -> System:
    """Build the system ``name`` from ``conf/system/<name>.yaml``, with keyword overrides.

    Example: ``make("paper", process_var=0.1)``.
    """
    path = config_dir() / "system" / f"{name}.yaml"
    if not path.is_file():
        raise UnknownNameError(
            f"unknown system '{name}'; registered systems: {', '.join(available())} "
            f"(add one with a class and conf/system/{name}.yaml)"
        )
    cfg = OmegaConf.load(path)
    unknown = sorted(set(overrides) - set(cfg.keys()))
    if unknown:
        valid = ", ".join(k for k in cfg.keys() if k != "_target_")
        raise ConfigError(f"system '{name}': unknown key(s) {unknown}; valid keys: {valid}")
    cfg = OmegaConf.merge(cfg, OmegaConf.create(overrides))
    return from_node(cfg)


def from_node(cfg: DictConfig | dict) -> System:
    """Build a system from a composed ``system`` config group (with ``_target_``)."""
    system = instantiate(cfg, "system", _convert_="all")
    if not isinstance(system, System):
        raise ConfigError(
            f"system config _target_ built a {type(system).__name__}, not a deepksoc System"
        )
    return system
