"""The read-outs of a lifted model: what the design step turns a model Ψ⁺ ≈ AΨ + B(Ψ)u into.

Every read-out is a :class:`LiftedPolicy` subclass named by ``_target_`` in its node of
``conf/design/default.yaml`` (``design.readout`` chooses the node): :meth:`LiftedPolicy.design`
computes what its gain file holds (:class:`~deepksoc.design.readouts.Design`), and
:meth:`LiftedPolicy.from_design` builds the policy from it, so the design step, the design check
and :func:`deepksoc.policies.load` never ask which read-out they hold.

* :class:`SOCLQR` (``lqr``) — the paper's dual controller (Fig. 2): u = −K_Ψ Ψ(η'_k) with
  η'_k = M(x_{k|k-1}, Σ_{k|k-1}) from the real filter, the one its model's data were made with;
* :class:`FiniteHorizon` (``finite_horizon``) — the design's time-varying gains, u_k = −K_kΨ_k;
* :class:`~deepksoc.policies.scheduled.SDRE`, :class:`~deepksoc.policies.scheduled.ILQR`
  (``sdre``, ``ilqr``) — a Riccati equation solved at each step's belief.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor

from deepksoc import info_state, models
from deepksoc.costs import Cost, Objective
from deepksoc.design import readouts
from deepksoc.design.readouts import Design
from deepksoc.errors import ShapeError
from deepksoc.policies.common import StepCounted
from deepksoc.simulate.policy import AffineGain, Policy, PolicyRecord


class LiftedPolicy(Policy):
    """What a policy of a lifted model holds (every read-out): the model, the cost it was
    designed for, its record (the model's data's filter and system, the file), its design's
    report, and Ψ(η) of a batch belief.

    A read-out class designs itself (:meth:`design`: the frozen-point LQR gain by default) and is
    built from its design (:meth:`from_design`); ``settings`` is the design's record
    (:func:`deepksoc.design.readouts.record`: the discount, the read-out's name and its node)."""

    @classmethod
    def design(cls, model, cost: Cost, settings: Mapping) -> Design:
        """The gain file's content for ``model`` under ``cost``: the stationary (a bilinear
        model's frozen-point) LQR gain."""
        result = readouts.stationary(model, cost, discount=settings.get("discount"))
        result.report["readout"] = settings.get("readout", "lqr")
        return Design(K=result.K, P=result.P, report=result.report)

    @classmethod
    def from_design(cls, model, design: Design, cost: Cost | None, settings: Mapping, *,
                    source: str | None = None) -> LiftedPolicy:
        """The policy of ``model`` with what :meth:`design` made."""
        raise NotImplementedError

    def _bind(self, model, cost: Cost | None, source: str | None,
              report: Mapping | None = None) -> None:
        self.model, self.cost = model, cost
        self.objective = None if cost is None else Objective(cost)
        self.record = PolicyRecord(filter=models.recorded_filter(model),
                                   system=models.recorded_system(model), source=source)
        self.report = dict(report or {})

    @property
    def state_dim(self) -> int:
        return self.model.state_dim

    def lifted(self, mean: Tensor, cov: Tensor) -> Tensor:
        """Ψ(M(x̂, Σ)) (B, N) of a batch belief."""
        if mean.shape[-1] != self.model.state_dim:
            raise ShapeError(f"mean has state dimension {mean.shape[-1]}, the model was fitted "
                             f"for {self.model.state_dim}")
        with torch.no_grad():
            return self.model.encode(info_state.encode(mean, cov).double())


class SOCLQR(LiftedPolicy):
    """u = −K_Ψ Ψ(M(x_{k|k-1}, Σ_{k|k-1})) for a lifted model and its gain K_Ψ (m, N).

    ``cost``: the cost the gain was designed for (the policy's objective; None when unknown);
    ``discount``: the design's γ (``design.discount``), kept for :meth:`redesigned`. The record's
    filter is the model's data's, the one the policy is made to run with; the evaluator refuses
    another one unless told otherwise.
    """

    name = "soc_lqr"

    def __init__(self, model, K: Tensor, cost: Cost | None = None, *,
                 discount: float | None = None, source: str | None = None,
                 report: Mapping | None = None):
        self.K = torch.as_tensor(K, dtype=torch.float64)
        if self.K.shape != (model.input_dim, model.lifted_dim):
            raise ShapeError(
                f"gain K has shape {tuple(self.K.shape)}, the model needs "
                f"({model.input_dim}, {model.lifted_dim})"
            )
        self._bind(model, cost, source, report)
        self.discount = discount

    @classmethod
    def from_design(cls, model, design: Design, cost: Cost | None, settings: Mapping, *,
                    source: str | None = None) -> SOCLQR:
        return cls(model, design.K, cost, discount=settings.get("discount"), source=source,
                   report=design.report)

    def details(self) -> dict:
        return {"model": self.model.kind, "lifted_dim": self.model.lifted_dim,
                "w": None if self.cost is None else self.cost.uncertainty_weight,
                "discount": self.discount}

    def affine_gain(self) -> AffineGain | None:
        """Ψ = [η; 1] (a DMD model without observables, the paper's): affine, fused; any other
        dictionary (observables, a deep encoder) is stepped in Python."""
        m = self.model
        if not isinstance(m, models.DMDModel) or m.observables or not m.constant:
            return None
        d = m.eta_dim
        return AffineGain.of(eta=self.K[:, :d], constant=self.K[:, d], n=m.state_dim)

    def redesigned(self, cost: Cost) -> SOCLQR:
        """The policy of the same model with its gain designed anew for ``cost``."""
        return soc_lqr(self.model, cost, discount=self.discount, source=self.record.source)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        return -(self.lifted(mean, cov) @ self.K.T)


def soc_lqr(model, cost: Cost, *, discount: float | None = None,
            source: str | None = None) -> SOCLQR:
    """The SOC-LQR policy of a lifted model, its gain designed for ``cost``."""
    settings = {"discount": discount}
    return SOCLQR.from_design(model, SOCLQR.design(model, cost, settings), cost, settings,
                              source=source)


class FiniteHorizon(StepCounted, LiftedPolicy):
    """u_k = −K_kΨ_k with the design's schedule K_0..K_{T−1} (T, m, N), k the step of the run
    (counted from :meth:`reset`); a run longer than T is refused at step T."""

    name = "soc_finite_horizon"

    def __init__(self, model, schedule: Tensor, cost: Cost | None = None, *,
                 source: str | None = None, report: Mapping | None = None):
        self.schedule = torch.as_tensor(schedule, dtype=torch.float64)
        if self.schedule.dim() != 3 or self.schedule.shape[1:] != (model.input_dim,
                                                                   model.lifted_dim):
            raise ShapeError(f"finite-horizon schedule has shape {tuple(self.schedule.shape)}, "
                             f"the model needs (T, {model.input_dim}, {model.lifted_dim})")
        self._bind(model, cost, source, report)
        self.reset()

    @classmethod
    def design(cls, model, cost: Cost, settings: Mapping) -> Design:
        """K_0..K_{T−1} of the finite-horizon problem (:func:`~deepksoc.design.readouts.finite_horizon`)."""
        fh = settings.get("finite_horizon") or {}
        return readouts.finite_horizon(model, cost, horizon=fh.get("horizon"),
                                       terminal_Q=fh.get("terminal_Q"),
                                       discount=settings.get("discount"))

    @classmethod
    def from_design(cls, model, design: Design, cost: Cost | None, settings: Mapping, *,
                    source: str | None = None) -> FiniteHorizon:
        return cls(model, design.schedule, cost, source=source, report=design.report)

    def details(self) -> dict:
        return {"model": self.model.kind, "horizon": self.schedule.shape[0]}

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        k = self._take_step(self.schedule.shape[0], "design.finite_horizon.horizon",
                            hint="; design it for the run's horizon")
        return -(self.lifted(mean, cov) @ self.schedule[k].T)
