"""The literature's controllers for the integrator with an unknown gain, y⁺ = y + b·u + e
(Åström & Helmersson, *Comput. Math. Appl.* 12A, 1986; Åström & Wittenmark, *Adaptive
Control*): the belief is (ŷ, b̂) with the variance P of b, and σ² is the variance of e.

* certainty equivalence, u = −ŷ/b̂, bounded (|u| ≤ ``limit``: it is unbounded as b̂ → 0);
* cautious control, u = −b̂ŷ/(b̂² + P), the one-step optimum: it shrinks the input where b is
  uncertain, and can turn the input off for good ("turn-off");
* Åström–Helmersson's approximate dual law (their eq. 5.1), fitted to their numerical solution of
  the Bellman equation, in the normalised variables η = ŷ/σ, β = b̂/√P, ν = u√P/σ:
  |ν| = (0.56 + |β|)/(2.2 + 0.08|β| + β²)·|η| + 1.9/(1.7 + β⁴), with the sign of −ηβ. The
  second term is the probing: largest where b is least known (β ≈ 0). Where ηβ = 0 the sign is
  +1 (either probes; the law leaves it open).

They read the current estimate (timing=current, the problem's own); each refuses a system
that is not of this form, by name (:func:`unknown_gain_sigma`).
"""

from __future__ import annotations

import torch
from torch import Tensor

from deepksoc import checks
from deepksoc.costs import Cost, Objective
from deepksoc.errors import ConfigError
from deepksoc.simulate.policy import Policy
from deepksoc.systems.unknown_gain import UnknownGainSystem


def unknown_gain_sigma(system, name: str) -> float:
    """σ of e; ConfigError naming the policy where ``system`` is not the unknown-gain integrator."""
    if not isinstance(system, UnknownGainSystem):
        raise ConfigError(f"policy.{name}: the unknown-gain integrator's law (y+ = y + b u + e, "
                          f"state (y, b)) does not apply to system '{system.name}' "
                          f"({type(system).__name__}); it applies to the systems built by "
                          f"deepksoc.systems.UnknownGainSystem (unknown_gain, astrom_helmersson)")
    return float(system.process_cov[0, 0]) ** 0.5


class _UnknownGainLaw(Policy):
    def __init__(self, system, cost: Cost):
        self.sigma = unknown_gain_sigma(system, self.name)
        self.objective = Objective(cost.replace(uncertainty_weight=0.0))

    @staticmethod
    def _belief(mean: Tensor, cov: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(ŷ, b̂, P) of a batch belief, each (B,)."""
        return mean[:, 0], mean[:, 1], cov[:, 1, 1]


class CertaintyEquivalentGain(_UnknownGainLaw):
    """u = −ŷ/b̂, |u| ≤ ``limit``."""

    name = "ce_gain"

    def __init__(self, system, cost: Cost, *, limit: float):
        super().__init__(system, cost)
        self.limit = checks.finite_number(f"policy.{self.name}.limit", limit, minimum=0.0)
        if self.limit == 0:
            raise ConfigError(f"policy.{self.name}.limit: must be > 0 (0 applies no input)")

    @classmethod
    def from_plant(cls, *, system, filter, cost: Cost, limit: float) -> CertaintyEquivalentGain:
        """``conf/policy/ce_gain.yaml`` (the home of its limit)."""
        return cls(system, cost, limit=limit)

    def details(self) -> dict:
        return {"limit": self.limit}

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        y, b, _ = self._belief(mean, cov)
        # b̂ = 0 exactly: the bound (the sign of −ŷ); −ŷ/b̂ elsewhere, bounded
        u = torch.where(b == 0, -torch.sign(y) * self.limit,
                        -y / torch.where(b == 0, torch.ones_like(b), b))
        return u.clamp(-self.limit, self.limit)[:, None]


class Cautious(_UnknownGainLaw):
    """u = −b̂ŷ/(b̂² + P)."""

    name = "cautious"

    @classmethod
    def from_plant(cls, *, system, filter, cost: Cost) -> Cautious:
        """``conf/policy/cautious.yaml``."""
        return cls(system, cost)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        y, b, P = self._belief(mean, cov)
        return (-b * y / (b * b + P))[:, None]


class AstromHelmerssonDual(_UnknownGainLaw):
    """Åström–Helmersson's approximate dual law (module docstring)."""

    name = "dual_ah"

    @classmethod
    def from_plant(cls, *, system, filter, cost: Cost) -> AstromHelmerssonDual:
        """``conf/policy/dual_ah.yaml``."""
        return cls(system, cost)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        y, b, P = self._belief(mean, cov)
        root = P.sqrt()
        eta, beta = y / self.sigma, b / root
        a = beta.abs()
        size = (0.56 + a) / (2.2 + 0.08 * a + beta * beta) * eta.abs() + 1.9 / (1.7 + beta ** 4)
        sign = torch.where(eta * beta > 0, -1.0, 1.0).to(size)
        return (sign * size * self.sigma / root)[:, None]
