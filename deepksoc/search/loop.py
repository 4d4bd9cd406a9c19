"""The differentiable closed loop the policy search trains through: the true plant with
reparameterised noise, the filter on the sampled measurements, the policy on the filter's η,
every trajectory of the batch stepped together in float64.

Gradients flow through everything the realised cost depends on: the plant (x⁺ = f(x, u) + w),
the measurement (y = h(x, u) + v, v scaled at the true state where Σv depends on it), and the
filter's mean and covariance (the Jacobians or sigma points at the estimate), so a policy is
credited for what its inputs teach the filter (the dual effect), not only for regulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from deepksoc import _linalg, checks, info_state, simulate
from deepksoc.costs import Cost, quadratic
from deepksoc.options import InitialState
from deepksoc.simulate.noise import sample_noise, scale_measurement_noise, zero_start
from deepksoc.systems.base import System


@dataclass
class LoopState:
    """x (B, n) true state, mean (B, n) x_{k|k-1}, cov (B, n, n) Σ_{k|k-1}; steps since reset."""

    x: Tensor
    mean: Tensor
    cov: Tensor
    steps: int = 0

    def detached(self) -> LoopState:
        return LoopState(self.x.detach(), self.mean.detach(), self.cov.detach(), self.steps)


def reset(system: System, n_traj: int, generator: torch.Generator, *, x0: InitialState | str,
          truncation: float | None) -> LoopState:
    """Fresh loops: the true x0 as ``search.x0`` says (zero or from the prior), the filter at the
    prior."""
    n = system.state_dim
    zero = checks.option(InitialState, "search.x0", x0) is InitialState.zero
    kwargs = zero_start(system) if zero else {}
    x = sample_noise(system, n_traj, 0, generator, truncation=truncation, **kwargs).x0
    return LoopState(x, system.initial_mean.expand(n_traj, n).clone(),
                     system.initial_cov.expand(n_traj, n, n).clone())


def step(system: System, filt, policy, state: LoopState, w: Tensor, v: Tensor, Q: Tensor,
         R: Tensor) -> tuple[LoopState, Tensor]:
    """One closed-loop step: u = π(η); y = h(x, u) + v; the filter updates and predicts;
    x⁺ = f(x, u) + w. w (B, n), v (B, p) (standard draws for state-dependent Σv).
    Returns the next state and the stage cost xᵀQx + uᵀRu (B,)."""
    x = state.x
    # differentiable, NaN where Σ is not positive definite (no raise: a run that lost
    # definiteness is dropped from the loss and restarted)
    u = policy(info_state.encode_unchecked(state.mean, state.cov))
    if system.state_dependent_noise:
        v = scale_measurement_noise(system, x, u, v)
    y = system.h(x, u) + v
    _, mean_next, cov_next = filt.transition(system, state.mean, state.cov, u, y, ops=_linalg.DENSE)
    cost = quadratic(x, Q) + quadratic(u, R)
    nxt = LoopState(system.f(x, u) + w, mean_next, cov_next, state.steps + 1)
    return nxt, cost


def run(system: System, filt, policy, state: LoopState, steps: int, generator: torch.Generator,
        Q: Tensor, R: Tensor, *, truncation: float | None) -> tuple[LoopState, Tensor]:
    """``steps`` steps with fresh noise from ``generator``: the final state and the stage
    costs (steps, B). Gradients flow unless the caller runs it under ``torch.no_grad``."""
    B = state.x.shape[0]
    noise = sample_noise(system, B, steps, generator, truncation=truncation)
    costs = []
    for k in range(steps):
        state, cost = step(system, filt, policy, state, noise.w[k].T, noise.v[k].T, Q, R)
        costs.append(cost)
    return state, torch.stack(costs, 0)


def broken(state: LoopState) -> Tensor:
    """(B,) mask of loops whose state or filter is no longer finite."""
    return ~(torch.isfinite(state.x).all(-1) & torch.isfinite(state.mean).all(-1)
             & torch.isfinite(state.cov).all((-1, -2)))


def validation_costs(plant: System, policy, *, seeds, horizon: int, x0, truncation, cost: Cost,
                     cap: float) -> Tensor:
    """Each validation seed's realised cost of ``policy`` (the evaluator's closed loop and
    realised cost, common random numbers across validations), capped at ``cap``, a diverged
    seed counted at the cap: where a policy blows up on some seeds (a CE gain on an unknown gain
    of the wrong sign), the uncapped mean is infinite for every policy and ranks none; capped,
    it ranks by how rarely and how badly they blow up."""
    noise = simulate.seed_noise(plant, seeds, horizon, truncation=truncation, x0=x0,
                                key="search.x0")
    run = simulate.closed_loop(plant, policy, noise, filter=policy.record.filter, compile=False)
    realised = cost.realised(run.x, run.u)
    realised = torch.where(run.diverged >= 0, torch.full_like(realised, float("nan")), realised)
    return torch.nan_to_num(realised, nan=cap, posinf=cap).clamp(max=cap)


def validation_cost(plant: System, policy, **kwargs) -> float:
    """The mean of :func:`validation_costs`."""
    return float(validation_costs(plant, policy, **kwargs).mean())


def clearly_better(candidate: Tensor, start: Tensor, *, z: float = 2.0,
                   relative: float = 1e-3) -> bool:
    """Whether per-seed costs ``candidate`` beat ``start`` on the same seeds by more than ``z``
    paired standard errors and by more than ``relative`` of the start's mean: what a searched
    policy must show to replace the policy it started from. A mean lower by noise alone is no
    evidence (measured on Åström–Helmersson: a search 0.06% lower on 64 validation seeds was 13%
    dearer on the evaluation's 1000), nor is a difference too small to matter."""
    diff = (candidate - start).double()
    mean = diff.mean()
    if not mean < -relative * start.double().mean().abs():
        return False
    return diff.numel() < 2 or bool(mean + z * diff.std() / diff.numel() ** 0.5 < 0)


# the MLP's input statistics come from the start policy on seeds apart from training and validation
STATISTICS_SEED = 900_000
STATISTICS_STEPS = 300


def start_statistics(system: System, filt, start, features, *, seed: int, horizon: int, x0,
                     truncation) -> tuple[list[float], list[float]]:
    """Mean and standard deviation of the features φ(η) (``features``) under the ``start``
    policy (a callable of the belief: the CE-LQR gain's u = −K0 x̂, or the search's base) on 64
    seeds from ``STATISTICS_SEED + seed``, over min(300, ``horizon``) steps: the MLP policy's
    input normalisation."""
    seeds = range(STATISTICS_SEED + seed, STATISTICS_SEED + seed + 64)
    noise = simulate.seed_noise(system, seeds, min(STATISTICS_STEPS, horizon),
                                truncation=truncation, x0=x0, key="search.x0")
    run = simulate.closed_loop(system, start, noise, filter=filt, compile=False)
    eta = run.eta[(run.diverged < 0)].reshape(-1, info_state.eta_dim(system.state_dim))
    phi = features(eta)
    return phi.mean(0).tolist(), phi.std(0).tolist()
