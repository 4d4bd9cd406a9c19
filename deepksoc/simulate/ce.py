"""Certainty-equivalence rollouts of the information state (eq. 9, Fig. 1).

With the innovation forced to zero, η = [x, vech(L)] evolves deterministically;
these rollouts are the training data of every lifted model. :func:`rollout` runs a
given input sequence; :func:`rollout_policy` closes the loop in CE mode, the inputs
computed from η by a policy at every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from deepksoc import checks, filters, info_state
from deepksoc.errors import ShapeError
from deepksoc.simulate import kernels
from deepksoc.simulate.kernels import (
    CompileMode,
    fresh_buffer,
    raise_on_divergence,
    run_kernel,
    use_compiled,
)
from deepksoc.simulate.policy import as_policy
from deepksoc.systems.base import System


@dataclass
class Rollout:
    """CE-mode trajectories. eta (B, T+1, d); u (B, T, m); mean and cov derived from η."""

    eta: Tensor
    u: Tensor

    @property
    def state_dim(self) -> int:
        return info_state.state_dim_of(self.eta.shape[-1])

    @property
    def mean(self) -> Tensor:
        """x^p_k: (B, T+1, n)."""
        return self.eta[..., : self.state_dim]

    @property
    def cov(self) -> Tensor:
        """Σ^p_{k|k-1} = L Lᵀ: (B, T+1, n, n)."""
        return info_state.decode(self.eta)[1]


def _initial_eta(system: System, mean0: Tensor, cov0: Tensor) -> Tensor:
    """Checked (mean0, cov0) -> η₀ (B, d), reusing the definiteness test's Cholesky factor."""
    checks.shape("mean0", mean0, (None, system.state_dim))
    B = mean0.shape[0]
    checks.shape("cov0", cov0, (B, system.state_dim, system.state_dim))
    checks.finite("mean0", mean0)
    ell = checks.spd_batch("cov0", cov0.to(system.dtype))
    return torch.cat([mean0.to(system.dtype), ell], -1)


def _buffer(out: Tensor | None, shape: tuple[int, ...], dtype) -> Tensor:
    if out is None:
        return fresh_buffer(shape, dtype)
    checks.shape("out", out, shape)
    if out.dtype != dtype or not out.is_contiguous():
        raise ShapeError(f"out: expected a contiguous {dtype} tensor, got {out.dtype}")
    return out


def rollout(
    system: System,
    mean0: Tensor,
    cov0: Tensor,
    u: Tensor,
    *,
    filter: filters.BeliefFilter = filters.PAPER_FILTER,
    compile: CompileMode = "auto",
    out: Tensor | None = None,
) -> Rollout:
    """Certainty-equivalence rollouts of the information state under given inputs.

    Args:
        system: the plant.
        mean0: x^p_0 (B, n).
        cov0: Σ_{0|-1} (B, n, n), symmetric positive definite.
        u: inputs (B, T, m).
        filter: the filter whose CE dynamics η follows, a Gaussian one of :mod:`deepksoc.filters`
            (the eKF, the paper's, by default).
        compile: fuse the step with ``torch.compile`` (True), never (False), or
            when the batch is large enough to repay compilation ("auto").
        out: optional float64 buffer of shape (T+1, d, B) (time-major, batch last: the
            layout the kernel writes) to fill instead of allocating one; reusing it
            across calls saves the first-touch cost of fresh memory, which for large
            batches is a large part of a rollout. The result's ``eta`` is a view of it.
    Returns:
        :class:`Rollout` with ``eta`` (B, T+1, d), ``u``, and derived ``mean``, ``cov``.
    Raises:
        FilterDivergenceError naming the trajectories (and first steps) whose
        covariance lost positive definiteness.
    """
    filt = filters.require(filter).certainty_equivalent()
    n, dtype = system.state_dim, system.dtype
    checks.shape("mean0", mean0, (None, n))
    B = mean0.shape[0]
    checks.shape("cov0", cov0, (B, n, n))
    checks.shape("u", u, (B, None, system.input_dim))
    T = u.shape[1]
    out = _buffer(out, (T + 1, info_state.eta_dim(n), B), dtype)
    compiled = use_compiled(system, B, T, compile)
    # u as (T, m, B) contiguous: a strided view would cost the kernel a cache miss per
    # trajectory-step
    u_t = None
    if compiled and B >= kernels.ROWS_MIN_BATCH:
        u_t = kernels.ce_step_zero(system, compile, mean0.to(dtype), cov0.to(dtype), u.to(dtype),
                                   out[0])
    if u_t is None:
        out[0] = _initial_eta(system, mean0, cov0).T
        checks.finite("u", u)
        u_t = u.to(dtype).permute(1, 2, 0).contiguous()
    totals = []
    for k in range(T):
        total, compiled = run_kernel(system, filt, "ce", compiled, compile, out[k], u_t[k],
                                     out[k + 1])
        totals.append(total)
    # the row-wise kernels summed every η they wrote: scan the buffer only if a sum is not finite
    if None in totals or not bool(torch.isfinite(torch.stack(totals).sum())):
        raise_on_divergence(out, "CE rollout")
    # A (B, T+1, d) view of the time-major storage: a transposing copy would cost
    # more than the whole rollout; .contiguous() is the caller's when needed.
    return Rollout(eta=out.permute(2, 0, 1), u=u.to(dtype))


def rollout_policy(
    system: System,
    policy,
    mean0: Tensor,
    cov0: Tensor,
    horizon: int,
    *,
    exploration: Tensor | None = None,
    filter: filters.BeliefFilter = filters.PAPER_FILTER,
    compile: CompileMode = "auto",
) -> Rollout:
    """CE rollouts in closed loop: u_k = policy(x^p_k, Σ^p_k) (+ exploration_k), then the CE step.

    Args:
        policy: a :class:`~deepksoc.simulate.policy.Policy` (or a function) mapping mean
            (B, n), cov (B, n, n) to u (B, m); reset first.
        mean0, cov0: the starting information states, (B, n) and (B, n, n).
        horizon: number of steps T.
        exploration: optional (B, T, m) added to the policy's inputs.
        filter: the filter, as for :func:`rollout`.
    Returns:
        :class:`Rollout` with η (B, T+1, d) and the applied inputs u (B, T, m).
    """
    filt = filters.require(filter).certainty_equivalent()
    policy = as_policy(policy)
    eta0 = _initial_eta(system, mean0, cov0)
    B = eta0.shape[0]
    checks.positive_int("horizon", horizon)
    m, dtype = system.input_dim, system.dtype
    if exploration is not None:
        checks.shape("exploration", exploration, (B, horizon, m))
        checks.finite("exploration", exploration)
    out = fresh_buffer((horizon + 1, eta0.shape[-1], B), dtype)
    u_all = torch.empty(horizon, m, B, dtype=dtype)
    out[0] = eta0.T
    compiled = use_compiled(system, B, horizon, compile)
    policy.reset()
    for k in range(horizon):
        mean_k, cov_k = info_state.decode_unchecked(out[k].T)
        u = policy(mean_k, cov_k)
        if not isinstance(u, Tensor) or u.shape != (B, m):
            got = tuple(u.shape) if isinstance(u, Tensor) else type(u).__name__
            raise ShapeError(f"policy returned {got}, expected a tensor of shape {(B, m)}")
        if exploration is not None:
            u = u + exploration[:, k]
        u_all[k] = u.T
        _, compiled = run_kernel(system, filt, "ce", compiled, compile, out[k], u_all[k],
                                 out[k + 1])
        # a policy fed a NaN state would spread it: stop at the first divergence
        raise_on_divergence(out[k + 1 : k + 2], f"CE closed loop (step {k + 1})")
    return Rollout(eta=out.permute(2, 0, 1), u=u_all.permute(2, 0, 1))


def sample_ce_inputs(
    system: System,
    n_traj: int,
    horizon: int,
    *,
    input_signal,
    initial_mean,
    initial_cov,
    generator: torch.Generator,
) -> tuple[Tensor, Tensor, Tensor]:
    """Draw (mean0 (N, n), cov0 (N, n, n), u (N, T, m)) in a fixed order from ``generator``."""
    checks.positive_int("data.n_traj", n_traj)
    checks.positive_int("data.horizon", horizon)
    mean0 = initial_mean.sample(system, n_traj, generator)
    cov0 = initial_cov.sample(system, n_traj, generator)
    u = input_signal.sample(system, n_traj, horizon, generator)
    return mean0, cov0, u
