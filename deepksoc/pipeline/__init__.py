"""The pipeline: the steps simulate → fit → design → train → evaluate (and the policy search)
as functions of their composed configs, each cached by its config and resumable, and the one
place that composes a config as its command line would (:func:`compose`).

* :mod:`.steps` — simulate, fit, design, evaluate (no Lightning);
* :mod:`.training` — train (the deep Koopman model) and search (the policy search), over one
  Lightning run skeleton;
* :mod:`.compare` — the models, searches and controllers the comparison scripts share.

The entry points (:mod:`deepksoc.cli`) are two-line wrappers over these functions, the demo
chains them, and the tests call them directly. A step whose output already exists, made from
the same inputs and config, returns it instead of recomputing it; a training run killed in its
folder resumes from its last checkpoint (:mod:`.cache`).
"""

from __future__ import annotations

import copy
import functools
import hashlib
import os
import pickle
from collections import OrderedDict
from pathlib import Path

from omegaconf import DictConfig

from deepksoc import config, schemas
from deepksoc import overrides as _overrides
from deepksoc._atomic import atomic_write
from deepksoc.errors import ConfigError
from deepksoc.overrides import check as check_overrides
from deepksoc.overrides import with_searchpath

__all__ = ["compose", "composition_folder", "keep_compositions"]

# compositions made in this process, by (config, overrides, the config files' digest): a
# benchmark composes the same step's config many times (each controller's, each cache key's),
# and Hydra takes 0.1 s a composition reading two dozen files
_COMPOSED: OrderedDict[tuple, DictConfig] = OrderedDict()
_KEPT = 256
# ... and across processes in this folder where one is set (keep_compositions): a rerun of the
# whole benchmark with everything else cached composes about 40 configs a problem
_DISK: Path | None = None


def keep_compositions(folder: str | os.PathLike | None) -> Path | None:
    """Keep compositions in ``folder`` across processes (None: in this process only): a file per
    composition, named by the digest of its config name, its overrides, every config file's
    text, the code that makes and checks it (the schemas, the overrides' checks) and Hydra's and
    OmegaConf's versions — an edit to any of them composes afresh; a file that does not read
    back is composed again and replaced. Returns the folder set before (to put back)."""
    global _DISK
    previous, _DISK = _DISK, None if folder is None else Path(folder)
    return previous


def composition_folder() -> Path | None:
    """The folder compositions are kept in (:func:`keep_compositions`; None: this process only)."""
    return _DISK


def _kept_path(key: tuple) -> Path | None:
    if _DISK is None or key is None:
        return None
    digest = hashlib.blake2b(repr(key).encode(), digest_size=16)
    digest.update(_code_digest().encode())
    return _DISK / f"{key[0]}-{digest.hexdigest()}.pkl"


@functools.cache
def _code_digest() -> str:
    """What makes a composition besides its files: the schemas, the overrides' checks, Hydra's
    and OmegaConf's versions (read once per process)."""
    import hydra
    import omegaconf

    digest = hashlib.blake2b(f"{hydra.__version__}/{omegaconf.__version__}".encode(), digest_size=16)
    for module in (schemas, config, _overrides):
        digest.update(Path(module.__file__).read_bytes())
    return digest.hexdigest()


def _read_kept(path: Path | None) -> DictConfig | None:
    if path is None or not path.is_file():
        return None
    try:
        with open(path, "rb") as fh:
            kept = pickle.load(fh)  # noqa: S301 - a file this package wrote in the user's folder
    except Exception:  # unreadable (another version's pickle, a damaged file): composed again
        return None
    return kept if isinstance(kept, DictConfig) else None


def compose(config_name: str, overrides=(), *, with_hydra: bool = False) -> DictConfig:
    """Compose ``conf/<config_name>.yaml`` with command-line style overrides, as the CLI does
    (``with_hydra``: with the ``hydra`` node, whose ``runtime.choices`` names each group's option).

    A mistyped key, an ill-typed value or an unknown group option raises :class:`ConfigError`
    carrying Hydra's message, which names the key (Hydra's own exceptions are chained).
    """
    from hydra import compose as _compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    schemas.register()
    overrides = list(overrides)
    check_overrides(config_name, overrides)
    # a search path of the caller's own names files no fingerprint covers: composed afresh
    key = None if with_hydra or any(o.startswith("hydra.searchpath") for o in overrides) \
        else (config_name, tuple(overrides), _fingerprint())
    if key in _COMPOSED:
        _COMPOSED.move_to_end(key)
        return copy.deepcopy(_COMPOSED[key])
    kept_at = _kept_path(key)
    kept = _read_kept(kept_at)
    if kept is not None:
        _remember(key, kept)
        return kept
    # inside a running @hydra.main app (python -m deepksoc.demo composes the other steps' configs)
    # Hydra is initialised already: set it aside for this composition, then put it back
    outer = GlobalHydra.instance().hydra if GlobalHydra.instance().is_initialized() else None
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(config.config_dir()), version_base="1.3"):
            composed = _compose(config_name=config_name, overrides=with_searchpath(overrides),
                                return_hydra_config=with_hydra)
    except (HydraException, OmegaConfBaseException) as exc:
        cause = exc.__cause__ if exc.__cause__ is not None else exc
        detail = str(exc) if cause is exc else f"{exc} ({cause})"
        raise ConfigError(f"{config_name}: {detail}") from exc
    finally:
        if outer is not None:
            GlobalHydra.instance().initialize(outer)
    schemas.check_ranges(composed)
    if key is not None:
        _remember(key, composed)
    if kept_at is not None:
        try:
            atomic_write(kept_at, lambda fh: pickle.dump(composed, fh, protocol=pickle.HIGHEST_PROTOCOL))
        except OSError as exc:
            raise ConfigError(f"compose_cache: cannot keep compositions in {_DISK} ({exc}); give "
                              f"a folder that can be written, or compose_cache=null") from exc
    return composed


def _remember(key: tuple, composed: DictConfig) -> None:
    _COMPOSED[key] = copy.deepcopy(composed)
    while len(_COMPOSED) > _KEPT:
        _COMPOSED.popitem(last=False)


def _fingerprint() -> str:
    """The digest of every config file's path and text (an edited, added or removed file makes
    a composition afresh; a time stamp can miss an edit within its resolution)."""
    digest = hashlib.blake2b(digest_size=16)
    for folder in config.config_dirs():
        for root, dirs, files in os.walk(folder):
            dirs.sort()
            for name in sorted(f for f in files if f.endswith(".yaml")):
                path = os.path.join(root, name)
                digest.update(path.encode() + b"\0")
                with open(path, "rb") as fh:
                    digest.update(fh.read() + b"\0")
    return digest.hexdigest()
