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

With the pole unknown too (y⁺ = a·y + b·u + e, :class:`~deepksoc.systems.UnknownPoleGainSystem`)
the CE law is u = −âŷ/b̂ and the cautious one minimises E[(ay + bu)²] over the joint belief of
(a, b): u = −(âb̂ + P_ab)ŷ/(b̂² + P_bb); Åström–Helmersson's dual law is fitted to a = 1 and
applies to the unknown gain alone.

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
from deepksoc.systems.unknown_gain import UnknownGainSystem, UnknownPoleGainSystem


def unknown_gain_sigma(system, name: str, *, pole: bool = True) -> float:
    """σ of e; ConfigError naming the policy where ``system`` is not the unknown-gain integrator
    (or, with ``pole``, the integrator with an unknown pole and gain)."""
    kinds = (UnknownGainSystem, UnknownPoleGainSystem) if pole else (UnknownGainSystem,)
    if not isinstance(system, kinds):
        applies = ("deepksoc.systems.UnknownGainSystem (unknown_gain, astrom_helmersson) and "
                   "deepksoc.systems.UnknownPoleGainSystem (astrom_helmersson_ab)" if pole else
                   "deepksoc.systems.UnknownGainSystem (unknown_gain, astrom_helmersson)")
        form = "y+ = a y + b u + e" if pole else "y+ = y + b u + e, state (y, b)"
        raise ConfigError(f"policy.{name}: the unknown-gain integrator's law ({form}) does not "
                          f"apply to system '{system.name}' ({type(system).__name__}); it "
                          f"applies to the systems built by {applies}")
    return float(system.process_cov[0, 0]) ** 0.5


class _UnknownGainLaw(Policy):
    pole = True  # applies with the pole unknown too

    def __init__(self, system, cost: Cost):
        self.sigma = unknown_gain_sigma(system, self.name, pole=self.pole)
        self.objective = Objective(cost.replace(uncertainty_weight=0.0))

    @staticmethod
    def _belief(mean: Tensor, cov: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """(ŷ, â, b̂, P_bb, P_ab) of a batch belief, each (B,): â = 1 and P_ab = 0 where the
        pole is known (state (y, b))."""
        if mean.shape[1] == 2:
            one = torch.ones_like(mean[:, 0])
            return mean[:, 0], one, mean[:, 1], cov[:, 1, 1], torch.zeros_like(one)
        return mean[:, 0], mean[:, 1], mean[:, 2], cov[:, 2, 2], cov[:, 1, 2]


class CertaintyEquivalentGain(_UnknownGainLaw):
    """u = −âŷ/b̂, |u| ≤ ``limit`` (â = 1 where the pole is known)."""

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
        y, a, b, _, _ = self._belief(mean, cov)
        # b̂ = 0 exactly: the bound (the sign of −âŷ); −âŷ/b̂ elsewhere, bounded
        u = torch.where(b == 0, -torch.sign(a * y) * self.limit,
                        -a * y / torch.where(b == 0, torch.ones_like(b), b))
        return u.clamp(-self.limit, self.limit)[:, None]


class Cautious(_UnknownGainLaw):
    """u = −(âb̂ + P_ab)ŷ/(b̂² + P_bb): −b̂ŷ/(b̂² + P) where the pole is known."""

    name = "cautious"

    @classmethod
    def from_plant(cls, *, system, filter, cost: Cost) -> Cautious:
        """``conf/policy/cautious.yaml``."""
        return cls(system, cost)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        y, a, b, P, cross = self._belief(mean, cov)
        return (-(a * b + cross) * y / (b * b + P))[:, None]


class AstromHelmerssonDual(_UnknownGainLaw):
    """Åström–Helmersson's approximate dual law (module docstring)."""

    name = "dual_ah"
    pole = False  # fitted to a = 1

    @classmethod
    def from_plant(cls, *, system, filter, cost: Cost) -> AstromHelmerssonDual:
        """``conf/policy/dual_ah.yaml``."""
        return cls(system, cost)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        y, _, b, P, _ = self._belief(mean, cov)
        root = P.sqrt()
        eta, beta = y / self.sigma, b / root
        a = beta.abs()
        size = (0.56 + a) / (2.2 + 0.08 * a + beta * beta) * eta.abs() + 1.9 / (1.7 + beta ** 4)
        sign = torch.where(eta * beta > 0, -1.0, 1.0).to(size)
        return (sign * size * self.sigma / root)[:, None]


class KnownParameters(_UnknownGainLaw):
    """The full-information floor of the unknown-gain integrators: the LQR law of the scalar
    y⁺ = a·y + b·u + e at the true (a, b), u = −abP/(R + b²P)·y, P the scalar Riccati
    solution of the loss's weights q (on y) and r (on u). It reads the true state only."""

    name = "full_information"
    needs_true_state = True

    def __init__(self, system, cost: Cost):
        super().__init__(system, cost)
        self.q = float(cost.state_weight(system.state_dim)[0, 0])
        self.r = float(cost.input_weight(system.input_dim)[0, 0])
        if not (self.q > 0 and self.r > 0):
            raise ConfigError(f"policy.{self.name}: the loss's weights on y and u must be > 0 "
                              f"(the scalar Riccati solution), got q = {self.q}, r = {self.r}")
        self.objective = Objective(cost, on_true_state=True)

    @classmethod
    def from_plant(cls, *, system, filter, cost: Cost) -> KnownParameters:
        """``conf/policy/full_information_known_parameters.yaml``."""
        return cls(system, cost)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        if true_state is None:
            raise ConfigError(f"policy.{self.name}: reads the true state; the closed loop "
                              f"passes it (true_state=)")
        x = true_state.double()
        y = x[:, 0]
        a, b = (torch.ones_like(y), x[:, 1]) if x.shape[1] == 2 else (x[:, 1], x[:, 2])
        q, r, b2 = self.q, self.r, b * b
        # b²P² + cP − qr = 0, c = r − qb² − a²r: the positive root, rationalised where c > 0
        c = r - q * b2 - a * a * r
        root = torch.sqrt(c * c + 4.0 * b2 * q * r)
        P = torch.where(c > 0, 2.0 * q * r / (c + root), (root - c) / (2.0 * b2).clamp_min(1e-300))
        return (-a * b * P / (r + b2 * P) * y)[:, None].to(true_state.dtype)
