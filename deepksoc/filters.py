"""The filters that carry the information state: the extended Kalman filter (the paper's) and
the unscented Kalman filter, one interface for every step of the pipeline; and the bootstrap
particle filter, for closed loops only.

A filter is a small frozen value, built from the ``filter`` config group (``conf/filter/ekf.yaml``,
``conf/filter/ukf.yaml``, ``conf/filter/pf.yaml``; ``filter=ukf`` on any command line). Datasets
record it in their metadata, models the filter of their data, and a step that reads a file
refuses another filter than the configured one (:func:`check_recorded`), as it does for the
system. The particle filter has no certainty-equivalence dynamics (its η, the particles' mean
and covariance, is not a function of the previous η): it can feed a policy in a closed loop
(``simulate.closed_loop``, ``deepksoc.evaluate filter=pf``), and every other step refuses it.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass
from typing import Any, ClassVar

from torch import Tensor

from deepksoc import ekf, pf, ukf
from deepksoc.errors import ConfigError, FilterMismatchError
from deepksoc.systems.base import System

NAMES = ("ekf", "ukf", "pf")


@dataclass(frozen=True)
class EKF:
    """The extended Kalman filter of :mod:`deepksoc.ekf` (Jacobians at the estimate)."""

    name: ClassVar[str] = "ekf"
    label: ClassVar[str] = "eKF"

    def params(self) -> dict[str, Any]:
        return {"name": self.name}

    def update_predict_ops(self, ops, system: System, mean, cov, u: Tensor, y: Tensor | None):
        return ekf.update_predict_ops(ops, system, mean, cov, u, y)

    def step(self, system: System, mean: Tensor, cov: Tensor, u: Tensor, y: Tensor | None = None):
        return ekf.step(system, mean, cov, u, y)

    def innovation(self, system: System, mean: Tensor, cov: Tensor, u: Tensor):
        return ekf.innovation(system, mean, cov, u)

    def check(self, system: System) -> None:
        """Every system with Jacobians suits the eKF: nothing to refuse."""


@dataclass(frozen=True)
class UKF:
    """The unscented Kalman filter of :mod:`deepksoc.ukf`; α, β, κ have their home in
    ``conf/filter/ukf.yaml`` (the module docstring says why 1, 2, 0)."""

    alpha: float
    beta: float
    kappa: float
    name: ClassVar[str] = "ukf"
    label: ClassVar[str] = "UKF"

    def __post_init__(self):
        for key in ("alpha", "beta", "kappa"):
            value = getattr(self, key)
            if not isinstance(value, (int, float)) or isinstance(value, bool) \
                    or not math.isfinite(value):
                raise ConfigError(f"filter.{key} must be a finite number, got {value!r}")
            object.__setattr__(self, key, float(value))

    def params(self) -> dict[str, Any]:
        return {"name": self.name, "alpha": self.alpha, "beta": self.beta, "kappa": self.kappa}

    def weights(self, n: int) -> ukf.Weights:
        return ukf.weights(n, self.alpha, self.beta, self.kappa)

    def update_predict_ops(self, ops, system: System, mean, cov, u: Tensor, y: Tensor | None):
        return ukf.update_predict_ops(ops, system, mean, cov, u, y, self.weights(system.state_dim))

    def step(self, system: System, mean: Tensor, cov: Tensor, u: Tensor, y: Tensor | None = None):
        return ukf.step(system, mean, cov, u, y, alpha=self.alpha, beta=self.beta, kappa=self.kappa)

    def innovation(self, system: System, mean: Tensor, cov: Tensor, u: Tensor):
        return ukf.innovation(system, mean, cov, u, self.weights(system.state_dim))

    def check(self, system: System) -> None:
        """Refuse parameters that give no sigma-point set for this system's state size."""
        try:
            self.weights(system.state_dim)
        except ConfigError as exc:
            raise ConfigError(f"filter (conf/filter/ukf.yaml, system '{system.name}'): "
                              f"{exc}") from None


@dataclass(frozen=True)
class PF:
    """The bootstrap particle filter of :mod:`deepksoc.pf` as the policy's filter, closed loops
    only: η_k is the mean and covariance of its ``particles`` per seed. ``particles`` has its
    home in ``conf/filter/pf.yaml``."""

    particles: int
    name: ClassVar[str] = "pf"
    label: ClassVar[str] = "PF"

    def __post_init__(self):
        pf.check_particles(self.particles, "filter.particles")

    def params(self) -> dict[str, Any]:
        return {"name": self.name, "particles": self.particles}

    def check(self, system: System) -> None:
        """Every system with a Gaussian noise model suits the particle filter."""


Filter = EKF | UKF | PF


def resolve(spec, system: System | None = None, *, closed_loop: bool = False) -> Filter:
    """A filter from a filter object, a name ('ekf', 'ukf', 'pf': its config group's settings)
    or a config node with ``_target_``; with ``system``, also checked against its state size.

    The particle filter only where the caller runs closed loops (``closed_loop=True``): every
    other step needs the certainty-equivalence dynamics of a Gaussian filter, and refuses it.
    """
    if isinstance(spec, str):
        built = _configured(spec)
    elif isinstance(spec, (EKF, UKF, PF)):
        built = spec
    else:
        built = _from_node(spec)
    if isinstance(built, PF) and not closed_loop:
        raise ConfigError(
            "filter=pf: the particle filter has no certainty-equivalence dynamics (its η, the "
            "particles' moments, is no function of the previous η); it can only feed a policy "
            "in a closed loop (deepksoc.evaluate, simulate.closed_loop). Rollouts, datasets, "
            "training, policy search and the MPC need filter=ekf or filter=ukf")
    if system is not None:
        built.check(system)
    return built


@functools.cache
def _configured(name: str) -> Filter:
    from deepksoc import config

    if name not in NAMES:
        raise ConfigError(f"filter: unknown filter {name!r}; choose one of {', '.join(NAMES)}")
    return _checked_type(config.build(f"filter/{name}"))


def _from_node(node) -> Filter:
    from deepksoc import config

    return _checked_type(config.instantiate(node, "filter"))


def _checked_type(built) -> Filter:
    if not isinstance(built, (EKF, UKF, PF)):
        raise ConfigError(f"filter: _target_ must build a deepksoc.filters filter, got "
                          f"{type(built).__name__}")
    return built


def from_record(record: dict | None) -> Filter:
    """The filter a file records (``Filter.params()``); files written before deepksoc recorded
    filters hold none and were all made by the eKF, its only filter then."""
    if not record:
        return EKF()
    name = record.get("name")
    if name == "ekf":
        return EKF()
    if name == "ukf":
        return UKF(**{k: record[k] for k in ("alpha", "beta", "kappa")})
    raise ConfigError(f"unknown recorded filter {record!r}; files record ekf or ukf (the "
                      f"particle filter makes no datasets or models)")


def describe(f: Filter) -> str:
    """'eKF' or 'UKF(α=1, β=2, κ=0)' for messages and tables."""
    if isinstance(f, UKF):
        return f"UKF(alpha={f.alpha:g}, beta={f.beta:g}, kappa={f.kappa:g})"
    if isinstance(f, PF):
        return f"PF({f.particles} particles)"
    return f.label


def check_recorded(recorded: Filter | None, current: Filter, what: str, *, allow: bool = False,
                   key: str | None = None) -> None:
    """Refuse ``what`` (a file, named in the message) if it was made with another filter.

    Args:
        allow: warn instead of refusing (the caller's ``key``, e.g. eval.allow_filter_mismatch).
        key: the setting that allows a mismatch, for the message; None where none does.
    Raises:
        FilterMismatchError naming both filters (and the setting that lets it go on).
    """
    if recorded is None or recorded == current:
        return  # None: a model that records no filter (fitted in memory); nothing to check
    message = (f"{what} was made with the {describe(recorded)}, the configured filter is the "
               f"{describe(current)}")
    if allow:
        warnings.warn(f"{message}; going on with the {current.label} ({key}=true)", UserWarning,
                      stacklevel=2)
        return
    escape = f", or set {key}=true to run it with the {current.label} anyway" if key else ""
    raise FilterMismatchError(f"{message}. Configure filter={recorded.name} (with its "
                              f"settings){escape}",
                              recorded=recorded.params(), configured=current.params())
