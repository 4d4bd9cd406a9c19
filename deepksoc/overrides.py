"""Command-line overrides checked before Hydra composes them.

Hydra refuses ``eval.n_seed=5`` with the hint "To append to your config use +eval.n_seed=5",
and ``+eval.n_seed=5`` then composes (``+`` adds a key even to a structured node) and runs with
the default ``eval.n_seeds``. Here every override's key is read against the entry point's
schema (:mod:`deepksoc.schemas`), with or without ``+``, and every group choice against the
group's files in each config folder; a miss is a :class:`~deepksoc.errors.ConfigError` that
names the key and, where one key or option is close, suggests it. Keys under nodes the schemas
type ``Any`` (a system's, a trainer's, a policy's parameters) are left to the class they build,
which refuses an unknown one by name; ``hydra.*`` is Hydra's.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib.util
import types
import typing
from collections.abc import Mapping
from pathlib import Path

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException
from omegaconf import OmegaConf

from deepksoc import config, schemas
from deepksoc.errors import ConfigError

# the sweep configs deepksoc ships and the Hydra plugin (its module, its package) each needs
PLUGINS = {("hydra/launcher", "local_parallel"): ("hydra_plugins.hydra_joblib_launcher",
                                                   "hydra-joblib-launcher"),
           ("hydra/launcher", "slurm"): ("hydra_plugins.hydra_submitit_launcher",
                                          "hydra-submitit-launcher"),
           ("hydra/sweeper", "optuna_search"): ("hydra_plugins.hydra_optuna_sweeper",
                                                 "hydra-optuna-sweeper")}

# what to say about a group a user adds options to
HOW_TO_ADD = {"system": "add one with a System subclass and system/<name>.yaml "
                        "(docs/adding-a-system.md)"}


def with_searchpath(overrides) -> list[str]:
    """``overrides`` with the folder of added configs (:func:`deepksoc.config.added_config_dir`)
    on Hydra's search path, joined to a ``hydra.searchpath`` the overrides set themselves."""
    overrides = list(overrides)
    added = config.added_config_dir()
    if added is None:
        return overrides
    entry = f"file://{added}"
    for i, text in enumerate(overrides):
        if text.startswith("hydra.searchpath="):
            listed = text.partition("=")[2].strip()
            inner = listed[1:-1].strip() if listed.startswith("[") else listed
            overrides[i] = f"hydra.searchpath=[{inner + ',' if inner else ''}{entry}]"
            return overrides
    return [*overrides, f"hydra.searchpath=[{entry}]"]


def check(config_name: str, overrides, config_dirs=()) -> None:
    """Refuse an override of ``conf/<config_name>.yaml`` whose key is not in its schema or whose
    group option has no file (``config_dirs``: folders given besides deepksoc's own)."""
    schema = schemas.SCHEMAS.get(f"{config_name}_schema")
    dirs = [*config.config_dirs(), *map(Path, config_dirs)]
    texts = [t for t in overrides if not t.startswith("hydra.searchpath=")]
    try:
        parsed = OverridesParser.create().parse_overrides(texts)
    except HydraException:
        return  # a malformed override: Hydra's own message names it
    _check_system_parameters(config_name, parsed)
    for override in parsed:
        key = override.key_or_group
        if key in ("hydra/launcher", "hydra/sweeper") and not override.is_delete():
            _check_plugin(key, override)
        if key.startswith("hydra") or override.is_delete():
            continue
        group = key.partition("@")[0]
        if "." not in group and any((d / group).is_dir() for d in dirs):
            _check_choice(group, override, dirs)
        elif schema is not None:
            _check_key(schema, key.split("."), override.input_line)


def _check_plugin(group: str, override) -> None:
    """A sweep config of deepksoc's whose Hydra plugin is not installed: say which to install
    (Hydra itself reports only that the plugin's own config cannot be found)."""
    needed = PLUGINS.get((group, override.get_value_element_as_str()))
    if needed is None:
        return
    module, package = needed
    try:
        found = importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        found = False
    if not found:
        raise ConfigError(f"{override.input_line} needs the Hydra plugin {package}, which is not "
                          f"installed: pip install 'deepksoc[sweep]' (or pip install {package})")


def _check_system_parameters(config_name: str, parsed) -> None:
    """``system.<key>=...`` where the system comes from the input file (``system: null``) has
    no node to set; Hydra's own refusal suggests a ``+`` that would build a system of nothing."""
    keys = [o.key_or_group for o in parsed]
    if "system" in keys or not any(k.startswith("system.") for k in keys):
        return
    path = config.config_file(f"{config_name}.yaml")
    defaults = OmegaConf.load(path).get("defaults", []) if path is not None else []
    if not any(isinstance(d, Mapping) and "system" in d and d["system"] is None
               for d in defaults):
        return
    line = next(o.input_line for o in parsed if o.key_or_group.startswith("system."))
    raise ConfigError(f"{line}: the system is read from the input file unless system=<name> is "
                      f"given; to run with other parameters name the system too: "
                      f"system=<name> {line}")


def _check_choice(group: str, override, dirs) -> None:
    options = sorted({p.stem for d in dirs for p in (d / group).glob("*.yaml")})
    if override.is_sweep_override():
        try:
            chosen = list(override.sweep_string_iterator())
        except (TypeError, ValueError):
            return
    else:
        chosen = [override.get_value_element_as_str()]
    for value in chosen:
        if value in options or value in ("null", "None"):
            continue
        close = difflib.get_close_matches(value, options, n=1, cutoff=0.6)
        hint = f"; did you mean {group}={close[0]}?" if close else "."
        how = f" To {HOW_TO_ADD[group]}." if group in HOW_TO_ADD else ""
        raise ConfigError(f"{override.input_line}: no option {value!r} in the config group "
                          f"{group!r} (options: {', '.join(options)}){hint}{how} Folders "
                          f"searched: {', '.join(map(str, dirs))}")


def _check_key(schema, parts: list[str], line: str) -> None:
    node = schema
    for depth, part in enumerate(parts):
        if not dataclasses.is_dataclass(node):
            return  # an Any, dict or list node: its own class checks what it takes
        names = [f.name for f in dataclasses.fields(node)]
        if part not in names:
            where = ".".join(parts[:depth])
            close = difflib.get_close_matches(part, names, n=1, cutoff=0.6)
            full = ".".join([*parts[:depth], close[0]]) if close else ""
            hint = f"; did you mean {full}?" if close else "."
            raise ConfigError(
                f"{line}: {'.'.join(parts[:depth + 1])} is not a setting "
                f"({f'{where} takes' if where else 'the top level takes'}: "
                f"{', '.join(n for n in names if not n.startswith('_'))}){hint} A '+' does not "
                f"add settings deepksoc does not read.")
        node = _concrete(typing.get_type_hints(node)[part])


def _concrete(hint):
    """The dataclass in ``X``, ``X | None`` or ``Optional[X]``; anything else as it is."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        inner = [a for a in typing.get_args(hint) if a is not type(None)]
        return inner[0] if len(inner) == 1 else hint
    return hint
