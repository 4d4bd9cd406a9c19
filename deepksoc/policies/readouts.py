"""A lifted model's read-out chosen by ``_target_``: the class its design's record names
(:func:`deepksoc.design.readouts.record`), its design and its policy, one call each; the design
step, the design check and :func:`deepksoc.policies.load` all go through here.

A gain file written before its record named the class (no ``_target_`` in its node) reads the
class the shipped ``conf/design/default.yaml`` names for its read-out.
"""

from __future__ import annotations

from collections.abc import Mapping

from hydra.utils import get_class
from omegaconf import OmegaConf

from deepksoc import checks, config
from deepksoc.costs import Cost
from deepksoc.design.readouts import Design
from deepksoc.errors import ConfigError
from deepksoc.options import ReadoutKind
from deepksoc.policies.lifted import LiftedPolicy


def readout_class(settings: Mapping, key: str = "design.readout") -> type[LiftedPolicy]:
    """The :class:`LiftedPolicy` subclass of the design record ``settings``; ConfigError naming
    ``key`` for an unknown read-out, ``design.<readout>._target_`` for a class that is none."""
    readout = checks.option(ReadoutKind, key, settings.get("readout", "lqr")).value
    target = (settings.get(readout) or {}).get("_target_") or _shipped_target(readout)
    try:
        cls = get_class(target)
    except Exception as exc:  # any import failure: the class is not there
        raise ConfigError(f"design.{readout}._target_: cannot import {target!r} ({exc})") from exc
    if not (isinstance(cls, type) and issubclass(cls, LiftedPolicy)):
        raise ConfigError(f"design.{readout}._target_: {target} is no read-out (a subclass of "
                          f"deepksoc.policies.lifted.LiftedPolicy)")
    return cls


def _shipped_target(readout: str) -> str:
    shipped = OmegaConf.load(config.PACKAGED / "design" / "default.yaml")
    return str(shipped[readout]["_target_"])


def design(model, cost: Cost, settings: Mapping) -> Design:
    """The design of the read-out ``settings`` records, for ``model`` under ``cost``."""
    return readout_class(settings).design(model, cost, settings)


def policy(model, made: Design, cost: Cost | None, settings: Mapping, *,
           source: str | None = None, key: str = "design.readout") -> LiftedPolicy:
    """The policy of ``model``'s read-out from its design ``made`` (a gain file's content)."""
    return readout_class(settings, key).from_design(model, made, cost, settings, source=source)
