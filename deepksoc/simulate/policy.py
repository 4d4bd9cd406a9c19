"""The policy contract: what every closed loop runs, whatever made the policy.

A :class:`Policy` maps a batch belief (x_{k|k-1} (B, n), Σ_{k|k-1} (B, n, n)) to inputs
u (B, m). It may carry state across steps (a receding-horizon plan), which :meth:`Policy.reset`
forgets at the start of every run; it records what made it (:class:`PolicyRecord`: the filter
and system it was made for, the file it came from), which the evaluator checks against the run's;
it names the cost its design minimised (``objective``, the evaluator's ``design_objective``) and
what its design reported (``report``, the evaluator's design check);
and the full-information floor says ``needs_true_state``, so that the closed loop hands it the
true state x_k in the same call (``true_state=``), and no other policy ever sees it.

A policy that is affine in [η; x; 1] says so (:meth:`Policy.affine_gain`: its gain on that vector),
and the closed loop then computes it inside its fused step instead of calling it.

The concrete policies live in :mod:`deepksoc.policies`; a plain function ``(mean, cov) -> u``
runs as a policy too (:func:`as_policy`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar

import torch
from torch import Tensor

from deepksoc import info_state
from deepksoc.costs import Objective
from deepksoc.errors import ConfigError
from deepksoc.filters import BeliefFilter


@dataclass(frozen=True)
class PolicyRecord:
    """What made a policy: the filter of its design's data or training (None: made for any
    filter), the plant's ``System.params()`` (None: unrecorded), and the file it was loaded
    from (None: built in memory)."""

    filter: BeliefFilter | None = None
    system: dict[str, Any] | None = None
    source: str | None = None


@dataclass(frozen=True)
class AffineGain:
    """u = −K [η_k; x_k; 1] for a policy affine in the belief η = [x_{k|k-1}, vech L], the true
    state and a constant: CE-LQR (K on x_{k|k-1}), the full-information floor (K on x_k), SOC-LQR
    on a DMD model with Ψ = [η; 1] (its K_Ψ). The closed loop computes it inside its fused step;
    every such policy of a (system, filter) shares that one compiled step, K being an argument.
    K: (m, d + n + 1)."""

    K: Tensor

    @classmethod
    def of(cls, *, eta: Tensor | None = None, state: Tensor | None = None,
           constant: Tensor | None = None, n: int) -> AffineGain:
        """The gain with the blocks given, zero elsewhere: on η's leading entries (m, ≤ d;
        (m, n) is a gain on x_{k|k-1}), on x (m, n), on the constant (m,)."""
        d = info_state.eta_dim(n)
        m = next(t for t in (eta, state, constant) if t is not None).shape[0]
        K = torch.zeros(m, d + n + 1, dtype=torch.float64)
        if eta is not None:
            K[:, :eta.shape[1]] = eta
        if state is not None:
            K[:, d:d + n] = state
        if constant is not None:
            K[:, -1] = constant
        return cls(K)


class Policy(ABC):
    """u = π(x_{k|k-1}, Σ_{k|k-1}) for a batch (module docstring)."""

    name: ClassVar[str] = "policy"
    needs_true_state: ClassVar[bool] = False
    record: PolicyRecord = PolicyRecord()
    objective: Objective | None = None
    # what its design found (a read-out's design report, its CE check ``ce_check``): empty for a
    # policy that was not designed from a model
    report: Mapping[str, Any] = MappingProxyType({})

    @abstractmethod
    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        """mean (B, n), cov (B, n, n) [, true_state (B, n)] -> u (B, m)."""

    def reset(self) -> None:  # noqa: B027 - a stateless policy has nothing to reset
        """Forget what an earlier run left behind (a stateless policy has nothing to forget)."""

    def prepare(self, mean: Tensor, cov: Tensor) -> None:  # noqa: B027 - most need nothing
        """Get ready for a run from the beliefs (B, n), (B, n, n) it starts at, before the loop
        times anything: compile what the run will call (nothing by default). The run's
        results must not depend on it."""

    def fallbacks(self) -> Tensor | None:
        """(B,) per trajectory of the current run, the steps at which the policy fell back on
        a gain it keeps for where its own is not to be trusted (:mod:`deepksoc.policies.scheduled`);
        None (the default): it has no fallback."""
        return None

    def affine_gain(self) -> AffineGain | None:
        """The policy as u = −K [η; x; 1] where it is one (:class:`AffineGain`), so the closed loop
        can fuse it into its step; None (the default): the loop calls the policy every step."""
        return None

    def details(self) -> dict:
        """What this policy is beyond its class (its gain's size, its weight, its horizon):
        shown by ``repr``."""
        return {}

    def __repr__(self) -> str:
        made = ", ".join(f"{k}={v}" for k, v in (
            *self.details().items(),
            ("filter", self.record.filter and self.record.filter.describe()),
            ("system", (self.record.system or {}).get("name")),
            ("source", self.record.source)) if v)
        return f"{type(self).__name__}({self.name}{', ' + made if made else ''})"


class FunctionPolicy(Policy):
    """A function ``(mean, cov) -> u`` as a policy: no record, no objective, nothing to reset."""

    def __init__(self, fn: Callable[[Tensor, Tensor], Tensor], name: str = "function"):
        self.fn, self.name = fn, name

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        return self.fn(mean, cov)


def as_policy(policy) -> Policy:
    """``policy`` if it is a :class:`Policy`; a plain function wrapped in a FunctionPolicy."""
    if isinstance(policy, Policy):
        return policy
    if callable(policy):
        return FunctionPolicy(policy)
    raise ConfigError(f"policy: expected a deepksoc Policy or a function (mean, cov) -> u, got "
                      f"{type(policy).__name__}")
