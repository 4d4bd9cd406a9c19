"""The plant's own LQR family: certainty equivalence, the full-information floor, their
finite-horizon forms, and u = 0.

* :class:`CELQR` — certainty equivalence: u = −K x_{k|k-1}, K the plant's LQR gain (with
  whichever filter the loop runs);
* :class:`FullInformationLQR` — LQR on the true state: the floor no output-feedback policy can
  beat (the closed loop hands it the true state);
* :class:`FiniteHorizonLQR` — both over a finite horizon, with the cost's terminal weight;
* :class:`ZeroInput` — u = 0, a yardstick.

Each is built from ``conf/policy/<name>.yaml`` by ``_target_`` (``from_plant``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from deepksoc import checks, design
from deepksoc.costs import Cost, Objective
from deepksoc.errors import ShapeError
from deepksoc.filters import BeliefFilter
from deepksoc.policies.common import StepCounted, shown
from deepksoc.simulate.policy import AffineGain, Policy


class CELQR(Policy):
    """u = −K x_{k|k-1} (K: (m, n)), the LQR gain for the cost's Q, R (its design ignores Σ:
    its objective is the cost with w = 0)."""

    name = "ce_lqr"

    def __init__(self, K: Tensor, cost: Cost):
        self.K = torch.as_tensor(K, dtype=torch.float64)
        self.objective = Objective(cost.replace(uncertainty_weight=0.0))

    @classmethod
    def from_plant(cls, *, system, filter: BeliefFilter, cost: Cost) -> CELQR:
        """``conf/policy/ce_lqr.yaml``: the plant's certainty-equivalence gain."""
        return cls(design.ce_gain(system, cost).K, cost)

    def details(self) -> dict:
        return {"K": shown(self.K)}

    def affine_gain(self) -> AffineGain:
        return AffineGain.of(eta=self.K, n=self.K.shape[1])  # x_{k|k-1}: η's first n entries

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        return -(mean @ self.K.T)


class FullInformationLQR(Policy):
    """u = −K x_k on the true state; ``closed_loop`` passes it ``true_state``."""

    name = "full_information"
    needs_true_state = True

    def __init__(self, K: Tensor, cost: Cost):
        self.K = torch.as_tensor(K, dtype=torch.float64)
        self.objective = Objective(cost, on_true_state=True)

    @classmethod
    def from_plant(cls, *, system, filter: BeliefFilter, cost: Cost) -> FullInformationLQR:
        """``conf/policy/full_information.yaml``: the plant's LQR gain on the true state."""
        return cls(design.ce_gain(system, cost).K, cost)

    def details(self) -> dict:
        return {"K": shown(self.K)}

    def affine_gain(self) -> AffineGain:
        return AffineGain.of(state=self.K, n=self.K.shape[1])

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        if true_state is None:
            raise ShapeError("FullInformationLQR needs the true state (run it through closed_loop)")
        return -(true_state @ self.K.T)


class FiniteHorizonLQR(StepCounted):
    """Certainty equivalence over a finite horizon T: u_k = −K_k x̂_k with the time-varying LQR
    gains of the plant's (A, B) (exact for a linear f, else at the prior mean, as
    :func:`deepksoc.design.ce_gain`), the cost's Q and R and its terminal weight Q_N
    (``cost.terminal_Q``); ``on_true_state``: the same gains on x_k (the full-information floor
    of a finite-horizon problem). k counts from :meth:`reset`; a run longer than T is refused."""

    def __init__(self, system, cost: Cost, *, horizon: int, on_true_state: bool):
        self.name = "full_information" if on_true_state else "ce_lqr"
        self.needs_true_state = on_true_state
        T = checks.positive_int(f"policy.{self.name}.horizon", horizon)
        n, m = system.state_dim, system.input_dim
        x0, u0 = system.initial_mean[None], torch.zeros(1, m, dtype=system.dtype)
        A, B = system.jac_f(x0, u0)[0].double(), system.jac_f_u(x0, u0)[0].double()
        Q, R, P = cost.state_weight(n), cost.input_weight(m), cost.terminal_weight(n)
        gains = []
        for _ in range(T):
            K = torch.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
            P = Q + A.T @ P @ (A - B @ K)
            P = 0.5 * (P + P.T)
            gains.append(K)
        self.schedule = torch.stack(gains[::-1])  # (T, m, n)
        self.objective = Objective(cost.replace(uncertainty_weight=0.0), on_true_state)
        self.reset()

    @classmethod
    def from_plant(cls, *, system, filter: BeliefFilter, cost: Cost, horizon: int,
                   on_true_state: bool) -> FiniteHorizonLQR:
        """``conf/policy/ce_lqr_finite_horizon.yaml``, ``full_information_finite_horizon.yaml``."""
        return cls(system, cost, horizon=horizon, on_true_state=on_true_state)

    def details(self) -> dict:
        return {"horizon": self.schedule.shape[0]}

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        x = true_state if self.needs_true_state else mean
        if x is None:
            raise ShapeError(f"policy {self.name} needs the true state (run it through "
                             f"closed_loop)")
        K = self.schedule[self._take_step(self.schedule.shape[0], f"policy.{self.name}.horizon")]
        return -(x.to(K.dtype) @ K.T)


class ZeroInput(Policy):
    """u = 0 (no design: no objective)."""

    name = "zero"

    def __init__(self, input_dim: int):
        self.input_dim = checks.positive_int("input_dim", input_dim)

    @classmethod
    def from_plant(cls, *, system, filter: BeliefFilter, cost: Cost) -> ZeroInput:
        """``conf/policy/zero.yaml``."""
        return cls(system.input_dim)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        return mean.new_zeros(mean.shape[0], self.input_dim)
