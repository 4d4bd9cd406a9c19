"""Plants, chosen by name from ``conf/system/<name>.yaml``.

Adding a system is writing a :class:`System` subclass and a YAML file whose
``_target_`` names it; :func:`build` and every Hydra entry point find it there.
"""

from __future__ import annotations

import difflib
from typing import Any

import torch
from hydra.utils import get_class
from omegaconf import DictConfig, OmegaConf

from deepksoc.config import config_file, group_options, instantiate, load_option
from deepksoc.errors import ConfigError, UnknownNameError
from deepksoc.systems.base import System
from deepksoc.systems.light_dark import LightDarkSystem
from deepksoc.systems.linear import LinearSystem
from deepksoc.systems.paper import PaperSystem
from deepksoc.systems.recorded import check as check_recorded
from deepksoc.systems.sensors import ScalarSensorSystem, UnknownPoleSystem
from deepksoc.systems.unknown_gain import UnknownGainSystem, UnknownPoleGainSystem

__all__ = ["System", "PaperSystem", "LinearSystem", "LightDarkSystem", "UnknownGainSystem",
           "UnknownPoleGainSystem",
           "ScalarSensorSystem", "UnknownPoleSystem",
           "build", "from_record", "of_config_or_file", "available", "check_recorded",
           "DEFAULT"]

# the system of a step that neither its config nor any file it reads names
DEFAULT = "paper"


def available() -> list[str]:
    """Names of the registered systems (the YAML files in ``conf/system``)."""
    return group_options("system")


def build(spec: str | DictConfig | dict | System | None, **overrides: Any) -> System:
    """The system of ``spec``: a name (``conf/system/<name>.yaml``, with keyword overrides of
    its keys), a composed ``system`` config node (with ``_target_``), or a System as it is.

    Example: ``build("paper", process_var=0.1)``.
    """
    if isinstance(spec, System):
        return _checked(spec)
    if not isinstance(spec, str):
        if overrides:
            raise ConfigError("system: keyword overrides go with a system's name, not a node")
        return _from_node(spec)
    name = spec
    path = config_file(f"system/{name}.yaml")
    if path is None:
        raise UnknownNameError(
            f"unknown system '{name}'; registered systems: {', '.join(available())} "
            f"(add one with a class and conf/system/{name}.yaml)"
        )
    cfg = load_option("system", name)
    unknown = sorted(set(overrides) - set(cfg.keys()))
    if unknown:
        valid = [str(k) for k in cfg.keys() if k != "_target_"]
        close = difflib.get_close_matches(unknown[0], valid, n=1, cutoff=0.6)
        hint = f"; did you mean {close[0]}?" if close else ""
        raise ConfigError(f"system '{name}': unknown key(s) {unknown}; valid keys: "
                          f"{', '.join(valid)}{hint}")
    cfg = OmegaConf.merge(cfg, OmegaConf.create(overrides))
    return _from_node(cfg)


def _from_node(cfg: DictConfig | dict | None) -> System:
    """Build a system from a composed ``system`` config group (with ``_target_``)."""
    if cfg is None:
        raise ConfigError(f"system: none chosen; give system=<name> (one of "
                          f"{', '.join(available())})")
    system = instantiate(cfg, "system", _convert_="all")
    if not isinstance(system, System):
        raise ConfigError(
            f"system config _target_ built a {type(system).__name__}, not a deepksoc System"
        )
    return _checked(system)


def _checked(system: System) -> System:
    """``system`` once its methods passed :meth:`System.check_definition` (tried once per
    object: a system is built once and used for a whole run)."""
    if not system.__dict__.get("_definition_checked"):
        system.check_definition()
        system._definition_checked = True
    return system


def from_record(record: dict | None, what: str) -> System:
    """The system ``what`` (a file) records (:meth:`System.params`): its class built with the
    arguments it recorded, or, for a record without them (older files), the registered system
    of its name, which must then match the record."""
    if not record:
        raise ConfigError(f"system: not given, and {what} records none; give system=<name>")
    arguments = record.get("arguments")
    if arguments is None:
        system = build(record["name"])
    else:
        unbuildable = {k: v for k, v in arguments.items()
                       if isinstance(v, str) and v.startswith("<") and v.endswith(">")}
        if unbuildable:
            raise ConfigError(f"system: {what} records arguments that have no file form "
                              f"({unbuildable}); give system=<name>")
        if isinstance(arguments.get("dtype"), str):
            arguments = {**arguments, "dtype": getattr(torch, arguments["dtype"].split(".")[-1])}
        try:
            cls = get_class(record["class"])
        except Exception as exc:  # any import failure: the class is not there
            raise ConfigError(f"system: {what} records the class {record['class']}, which "
                              f"cannot be imported here ({exc}); give system=<name>") from exc
        system = cls(**arguments)
    check_recorded(record, system, what, allow=False)
    return system


def of_config_or_file(node, record: dict | None, what: str, *, allow: bool) -> System:
    """The configured system (``node``), checked against ``record`` (the file ``what``'s);
    or, where the config names none (``system`` left null), the one the file records."""
    if node is None:
        return from_record(record, what)
    system = build(node)
    check_recorded(record, system, what, allow=allow)
    return system


def default_node() -> DictConfig:
    """The config node of :data:`DEFAULT` (``system/<DEFAULT>.yaml``)."""
    return OmegaConf.load(config_file(f"system/{DEFAULT}.yaml"))
