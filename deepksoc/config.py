"""Where the Hydra configs live and how objects are built from them.

Composing an entry point's config as its command line would is :func:`deepksoc.pipeline.compose`
(it needs the structured schemas, which sit above this module); this module builds objects from
config files and nodes, and is all that the systems and filters need.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from deepksoc.errors import ConfigError, DeepKSOCError

_ENV = "DEEPKSOC_CONFIG_DIR"
PACKAGED = Path(__file__).resolve().parent / "conf"
# the entry points' primary configs (the top-level files of conf/): a folder holding all of them
# is a full copy of conf/
ENTRY_CONFIGS = tuple(sorted(p.stem for p in PACKAGED.glob("*.yaml")))


def _user_dir() -> tuple[Path | None, bool]:
    """``$DEEPKSOC_CONFIG_DIR`` (or None) and whether it is a full copy of the configs."""
    value = os.environ.get(_ENV)
    if not value:
        return None, False
    path = Path(value).expanduser().resolve()
    if not path.is_dir():
        raise ConfigError(f"{_ENV}={value}: no such folder")
    held = [name for name in ENTRY_CONFIGS if (path / f"{name}.yaml").is_file()]
    if held and len(held) < len(ENTRY_CONFIGS):
        missing = sorted(set(ENTRY_CONFIGS) - set(held))
        raise ConfigError(
            f"{_ENV}={path} holds some entry points' configs ({', '.join(held)}) but not "
            f"{', '.join(missing)}: it must be either a full copy of deepksoc's conf/ or a folder "
            f"of added configs only (e.g. system/<yours>.yaml)")
    return path, bool(held)


def config_dir() -> Path:
    """The primary ``conf/`` folder: ``$DEEPKSOC_CONFIG_DIR`` when it is a full copy of the
    configs, else the one shipped inside the package (``deepksoc/conf``, package data: found by
    an installed wheel as by a checkout)."""
    user, full = _user_dir()
    path = user if full else PACKAGED
    if not (path / "system").is_dir():
        raise ConfigError(
            f"config folder {path} has no system/ group; set {_ENV} to a folder holding a copy "
            f"of deepksoc's conf/ (or reinstall deepksoc: its configs ship with the package)"
        )
    return path


def added_config_dir() -> Path | None:
    """``$DEEPKSOC_CONFIG_DIR`` when it holds added configs only (e.g. ``system/<yours>.yaml``):
    searched after the primary folder (Hydra's ``hydra.searchpath``). A file there that the
    primary folder has too is refused, since it would never be read."""
    user, full = _user_dir()
    if user is None or full:
        return None
    primary = config_dir()
    shadowed = sorted(str(p.relative_to(user)) for p in user.rglob("*.yaml")
                      if (primary / p.relative_to(user)).is_file())
    if shadowed:
        raise ConfigError(
            f"{_ENV}={user}: {', '.join(shadowed)}: shipped with deepksoc too, and a folder of "
            f"added configs cannot replace a shipped one; rename yours, or make {_ENV} a full copy of conf/ "
            f"(cp -r {primary} <folder>) and edit it there")
    return user


def config_dirs() -> list[Path]:
    """Every folder configs are read from, in the order they are searched."""
    added = added_config_dir()
    return [config_dir()] + ([added] if added is not None else [])


def config_file(relative: str) -> Path | None:
    """The first ``<folder>/<relative>`` of :func:`config_dirs` that exists, or None."""
    return next((d / relative for d in config_dirs() if (d / relative).is_file()), None)


def group_options(group: str) -> list[str]:
    """The options of config group ``group`` (its YAML files' stems) in every config folder."""
    return sorted({p.stem for d in config_dirs() for p in (d / group).glob("*.yaml")})


def load_option(group: str, name: str) -> DictConfig:
    """The node of ``conf/<group>/<name>.yaml`` as Hydra composes it alone: a ``defaults`` list
    of other options of the same group (and ``_self_``) merged in its order, so that an option
    that extends another (conf/system/astrom_helmersson_b05.yaml) builds outside a composition
    too."""
    path = config_file(f"{group}/{name}.yaml")
    if path is None:
        raise ConfigError(f"{group}: no option {name!r} (options: "
                          f"{', '.join(group_options(group))})")
    cfg = OmegaConf.load(path)
    defaults = cfg.pop("defaults", None)
    if not defaults:
        return cfg
    merged = OmegaConf.create({})
    for entry in list(defaults) + ([] if "_self_" in defaults else ["_self_"]):
        if entry == "_self_":
            merged = OmegaConf.merge(merged, cfg)
        elif isinstance(entry, str):
            merged = OmegaConf.merge(merged, load_option(group, entry))
        else:
            raise ConfigError(f"{group}/{name}.yaml: defaults entry {entry!r}: only options of "
                              f"the same group (and _self_) compose outside Hydra")
    return merged


def build(option: str, **kwargs: Any) -> Any:
    """The object of one config file, e.g. ``build("model/dmd")`` (a partial of ``fit_dmd``),
    ``build("data/paper.input")`` (a node inside one): a Python caller gets the configured
    component without restating its settings. ``kwargs`` replace keys of that node or add the
    constructor's run-time arguments (an unknown one is refused by the class it builds).
    """
    file, _, node = option.partition(".")
    path = config_file(f"{file}.yaml")
    if path is None:
        raise ConfigError(f"no config {file}.yaml under {', '.join(map(str, config_dirs()))}")
    cfg = OmegaConf.load(path)
    for key in filter(None, node.split(".")):
        if key not in cfg:
            raise ConfigError(f"{file}.yaml has no key {key!r}")
        cfg = cfg[key]
    return instantiate(cfg, option, **kwargs)


def instantiate(cfg: DictConfig | dict, what: str, **kwargs: Any) -> Any:
    """``hydra.utils.instantiate`` that names the config group when construction fails."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate as _instantiate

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
        if isinstance(cause, ImportError) and "Error loading" in str(cause):
            missing = getattr(cause.__cause__, "name", None) or cfg._target_
            raise ConfigError(f"{what}: cannot build {cfg._target_}: "
                              f"{not_importable(cfg._target_, missing)}") from exc
        raise ConfigError(f"{what}: cannot build {cfg._target_}: {cause or exc}") from exc


def not_importable(target: str, module: str) -> str:
    """What to say of a ``_target_`` whose module cannot be imported."""
    return (f"the module {module!r} cannot be imported: {target}'s module must be importable "
            f"by the Python that runs this command: install its package (pip install -e <its "
            f"folder>) or put its folder on PYTHONPATH; `python -m` puts the current folder "
            f"on the path, a console script (deepksoc-<step>) does not "
            f"(docs/adding-a-system.md)")


def plain(value: Any) -> Any:
    """An OmegaConf node as plain Python (lists, dicts); anything else unchanged."""
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


def require_complete(cfg: DictConfig, command: str) -> None:
    """Refuse a config with mandatory values (``???``) left unset, naming every one."""
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        raise ConfigError(
            f"{command}: required value(s) not set: {', '.join(missing)}; give them on the "
            f"command line, e.g. python -m {command} {missing[0]}=..."
        )


def compile_kwargs(cfg: DictConfig) -> dict[str, Any]:
    """``{"compile": cfg.compile}``, or ``{}`` when the config leaves it null (the library's choice)."""
    value = cfg.get("compile")
    return {} if value is None else {"compile": value}


def container(cfg: DictConfig) -> dict[str, Any]:
    """A config node as plain, JSON-able Python (Enums as their names), for files' metadata."""
    return OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)


def dotted(node, prefix: str = "") -> dict[str, Any]:
    """A nested settings node (a config node or a dict) as {dotted key: value}: how a step's
    settings are handed to :meth:`~deepksoc.pipeline.problem.Problem.config` (the demo's
    ``demo.train``, a problem's ``benchmark.train``)."""
    out = {}
    for key, value in (container(node) if OmegaConf.is_config(node) else node or {}).items():
        if isinstance(value, dict) and value:
            out.update(dotted(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out
