"""Command-line overrides checked before Hydra composes them.

Hydra refuses ``eval.n_seed=5`` with the hint "To append to your config use +eval.n_seed=5",
and ``+eval.n_seed=5`` then composes (``+`` adds a key even to a structured node) and runs with
the default ``eval.n_seeds``. Here every override's key is read against the entry point's
schema (:mod:`deepksoc.schemas`), with or without ``+``, and every group choice against the
group's files in each config folder; a miss is a :class:`~deepksoc.errors.ConfigError` that
names the key and, where one key or option is close, suggests it. A key under a node the
schemas type ``Any`` (a system's, a trainer's, a policy's parameters) is read against the
chosen option's file and the arguments of the class its ``_target_`` names (a key the class
takes but the file does not list needs its ``+``); a value is read against its setting's type
(an integer, a number, a switch). ``hydra.*`` is Hydra's.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import importlib.util
import inspect
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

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
    in_options = []  # overrides of keys under Any nodes: read against the options' files
    for override in parsed:
        key = override.key_or_group
        if key in ("hydra/launcher", "hydra/sweeper") and not override.is_delete():
            _check_plugin(key, override)
        if key.startswith("hydra") or override.is_delete():
            continue
        group = key.partition("@")[0]
        if "." not in group and any((d / group).is_dir() for d in dirs):
            _check_choice(group, override, dirs)
        elif schema is not None and _check_key(schema, key.split("."), override):
            in_options.append(override)
    if in_options:
        chosen = _chosen_options(config_name, parsed)
        for override in in_options:
            _check_option_key(chosen, override)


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


def _check_key(schema, parts: list[str], override) -> bool:
    """Refuse a key the schema lacks and a value its setting's type cannot take; True where the
    key falls under a node the schema types ``Any`` (read against the option's file next)."""
    line = override.input_line
    node = schema
    for depth, part in enumerate(parts):
        if not dataclasses.is_dataclass(node):
            # a dict of named entries takes any name; an Any node: the option's file and class
            return node is Any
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
    _check_value(node, override)
    return False


_KINDS = {int: "an integer", float: "a number", bool: "true or false"}


def _check_value(hint, override) -> None:
    """A single value that the setting's type (int, float, bool) cannot take, named with what
    it takes (Hydra's own refusal is a block about its grammar and OmegaConf's nodes)."""
    kind = _KINDS.get(hint)
    if kind is None or override.is_sweep_override():
        return
    value = override.value()
    if value is None or (isinstance(value, str) and value.startswith("${")):
        return  # null (its own check says whether it may be) or an interpolation
    fits = {int: lambda v: isinstance(v, int) and not isinstance(v, bool),
            float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
            bool: lambda v: isinstance(v, bool)}[hint](value)
    if not fits:
        raise ConfigError(f"{override.input_line}: {override.key_or_group} takes {kind}, got "
                          f"{value!r}")


def _chosen_options(config_name: str, parsed) -> dict[str, tuple[str, str | None]]:
    """{package: (group, option)} of the entry point's defaults list with the overrides' group
    choices applied (``policy@policy.mpc: mpc`` is the package ``policy.mpc``)."""
    path = config.config_file(f"{config_name}.yaml")
    chosen = {}
    defaults = OmegaConf.load(path).get("defaults", []) if path is not None else []
    for entry in [*defaults, *({o.key_or_group + (f"@{o.package}" if o.package else ""):
                                o.get_value_element_as_str()} for o in parsed
                               if not o.is_delete() and "." not in o.key_or_group
                               and not o.is_sweep_override())]:
        if not isinstance(entry, Mapping):
            continue
        for key, option in entry.items():
            group, _, package = str(key).partition("@")
            if group.startswith("override "):
                group = group.removeprefix("override ")
            chosen[package or group] = (group, None if option in (None, "null") else option)
    return chosen


def _patched(chosen: dict, where: str, part: str) -> bool:
    """Whether a chosen option whose file patches another node (``# @package filter`` of
    conf/timing/, ``_global_`` of an experiment) sets ``<where>.<part>``."""
    for group, option in chosen.values():
        path = option and config.config_file(f"{group}/{option}.yaml")
        if not path:
            continue
        first = path.read_text().partition("\n")[0]
        if not first.startswith("# @package "):
            continue
        package = first.removeprefix("# @package ").strip()
        inside = where if package == "_global_" else (
            "" if where == package else where.removeprefix(package + ".")
            if where.startswith(package + ".") else None)
        if inside is None:
            continue
        node = config.load_option(group, option)
        found = OmegaConf.select(node, inside) if inside else node
        if OmegaConf.is_dict(found) and part in found.keys():
            return True
    return False


def _check_option_key(chosen: dict, override) -> None:
    """``<package>.<key>...`` read against the chosen option's file and the arguments of the
    class it builds: a key of neither is refused (with the closest), one of the class alone
    needs its ``+``."""
    parts = override.key_or_group.split(".")
    for cut in range(len(parts) - 1, 0, -1):
        package = ".".join(parts[:cut])
        if package in chosen:
            break
    else:
        return  # no option's node: the schema's Any leaf (e.g. compile) takes any value
    group, option = chosen[package]
    if option is None or config.config_file(f"{group}/{option}.yaml") is None:
        return  # the system read from the input file, or a bad choice refused by name above
    node = config.load_option(group, option)
    for depth in range(cut, len(parts)):
        part = parts[depth]
        if not OmegaConf.is_dict(node):
            return
        if part in node.keys():  # (`in node` is False for a key whose value is ???)
            if depth == len(parts) - 1:
                return
            node = node[part]
            continue
        where = ".".join(parts[:depth])
        takes = _class_arguments(node, override)
        if takes is None or (part in takes and override.is_add()):
            return  # a class that takes any keyword, or one of its arguments added with '+'
        if (not takes and override.is_add()) or _patched(chosen, where, part):
            return  # an entry added to a plain dict, or a key another option's file sets
        if part in takes:
            raise ConfigError(f"{override.input_line}: {where}.{part} is an argument of "
                              f"{node['_target_']} that {group}/{option}.yaml does not list: "
                              f"give it with a '+': +{override.input_line.lstrip('+')}")
        names = sorted({*(str(k) for k in node if not str(k).startswith("_")), *takes})
        close = difflib.get_close_matches(part, names, n=1, cutoff=0.6)
        hint = f"; did you mean {where}.{close[0]}?" if close else "."
        raise ConfigError(f"{override.input_line}: {where}.{part} is not a setting of "
                          f"{group}/{option}.yaml ({where} takes: {', '.join(names)}){hint} A "
                          f"'+' does not add settings its class does not take.")


def _located(target: str):
    """The object a dotted ``_target_`` names: the longest importable module, then attributes
    (``pkg.module.Class.from_plant``)."""
    parts = target.split(".")
    for cut in range(len(parts) - 1, 0, -1):
        try:
            found = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError as exc:
            if exc.name is not None and ".".join(parts[:cut]).startswith(exc.name) and cut > 1:
                continue  # not a module at this length: a shorter one holds the attribute
            raise
        for name in parts[cut:]:
            found = getattr(found, name)
        return found
    return importlib.import_module(target)


def _class_arguments(node, override) -> set[str] | None:
    """The keyword arguments of the class ``node``'s ``_target_`` builds (none for a node
    without one; None for one that takes any keyword or a partial)."""
    target = node.get("_target_")
    if not isinstance(target, str):
        return set()
    try:
        built = _located(target)
    except ImportError as exc:
        raise ConfigError(f"{override.input_line}: "
                          f"{config.not_importable(target, exc.name or target)}") from None
    except AttributeError:
        return None  # named wrongly: the build says so
    try:
        signature = inspect.signature(built)
    except (TypeError, ValueError):
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in signature.parameters.values()):
        return None
    return {p for p in signature.parameters if p != "self"}


def _concrete(hint):
    """The dataclass in ``X``, ``X | None`` or ``Optional[X]``; anything else as it is."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        inner = [a for a in typing.get_args(hint) if a is not type(None)]
        return inner[0] if len(inner) == 1 else hint
    return hint
