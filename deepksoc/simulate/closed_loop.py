"""Measured mode (Fig. 2): the true plant with its noise, the filter on the real measurements,
and a policy u_k = policy(x_{k|k-1}, Σ_{k|k-1}), every trajectory of the batch stepped together."""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import torch
from torch import Tensor

from deepksoc import checks, filters, info_state, pf
from deepksoc.errors import ConfigError, ShapeError
from deepksoc.simulate.ce import Policy
from deepksoc.simulate.kernels import CompileMode, run_kernel, use_compiled
from deepksoc.simulate.noise import Noise, scale_measurement_noise
from deepksoc.systems.base import System


@dataclass
class ClosedLoop:
    """Measured-mode trajectories, batch first.

    x (B, T+1, n) true state; eta (B, T+1, d) from (x_{k|k-1}, Σ_{k|k-1});
    mean_filt (B, T, n) x_{k|k}; u (B, T, m); y (B, T, p) the measurements the filter
    received; diverged (B,) first step at which the filter or plant became non-finite /
    non-PD, -1 where it never did; filter the filter that ran; policy_seconds (T,) the wall
    time of the policy's call at each step, for the whole batch.
    """

    x: Tensor
    eta: Tensor
    mean_filt: Tensor
    u: Tensor
    y: Tensor
    diverged: Tensor
    filter: filters.Filter
    policy_seconds: Tensor
    # (ŷ_k (B, T, p), S_k (B, T, p, p)) where the filter's predicted measurement is not a
    # function of η (the particle filter's); None where ``filter.innovation`` recomputes it
    innovation: tuple[Tensor, Tensor] | None = None

    @property
    def mean(self) -> Tensor:
        return self.eta[..., : self.x.shape[-1]]

    @functools.cached_property
    def cov(self) -> Tensor:
        """Σ_{k|k-1} (B, T+1, n, n), decoded once (every metric reads it)."""
        return info_state.decode(torch.nan_to_num(self.eta))[1]


def closed_loop(
    system: System,
    policy: Policy,
    noise: Noise,
    *,
    mean0: Tensor | None = None,
    cov0: Tensor | None = None,
    filter: filters.Filter | str = "ekf",
    compile: CompileMode = "auto",
    progress: bool = False,
) -> ClosedLoop:
    """Run the true plant and the filter on real measurements under ``policy`` (Fig. 2).

    A policy with a ``reset()`` method (one that carries state, such as a receding-horizon
    plan) is reset first. At step k: u_k = policy(x_{k|k-1}, Σ_{k|k-1}) (a policy with ``needs_true_state``
    also receives ``true_state=x_k``); y_k = h(x_k, u_k) + v_k; the filter
    updates with y_k and predicts with u_k; x_{k+1} = f(x_k, u_k) + w_k.

    Args:
        policy: maps mean (B, n), cov (B, n, n) to u (B, m).
        noise: from :func:`sample_noise`; reuse it across policies for common random numbers.
        mean0, cov0: the filter's prior, (B, n) and (B, n, n); the system's by default.
        filter: the filter in the loop, as for :func:`deepksoc.simulate.rollout`, or the
            particle filter ('pf', :class:`deepksoc.filters.PF`): its particles start as draws
            from the prior, η_k is their mean and covariance, and its draws come per seed
            from ``noise.seeds`` (0 … B−1 for noise from one generator), a stream of their
            own (:data:`deepksoc.pf.LOOP_STREAM`).
    Returns:
        :class:`ClosedLoop`. Trajectories that diverge are not raised on: ``.diverged``
        holds their first bad step and their records are NaN from then on, so an
        evaluator reports them instead of folding NaN into statistics. The other
        trajectories of the batch are unaffected.
    """
    filt = filters.resolve(filter, system, closed_loop=True)
    n, m = system.state_dim, system.input_dim
    dtype = system.dtype
    T, _, B = noise.w.shape
    if mean0 is None:
        mean0 = system.initial_mean.expand(B, n)
    if cov0 is None:
        cov0 = system.initial_cov.expand(B, n, n)
    checks.shape("mean0", mean0, (B, n))
    checks.shape("cov0", cov0, (B, n, n))
    checks.spd_batch("cov0", cov0)
    if noise.v_standard != system.state_dependent_noise:
        kind = {True: "state-dependent", False: "constant"}
        raise ConfigError(
            f"noise was drawn for a system with {kind[noise.v_standard]} measurement noise, "
            f"'{system.name}' has {kind[system.state_dependent_noise]} Σv: draw it with "
            f"sample_noise/seed_noise for this system")
    eta = torch.empty(T + 1, info_state.eta_dim(n), B, dtype=dtype)
    x = torch.empty(T + 1, n, B, dtype=dtype)
    mean_filt = torch.empty(T, n, B, dtype=dtype)
    u_all = torch.empty(T, m, B, dtype=dtype)
    x[0] = noise.x0.T
    particles = None
    if isinstance(filt, filters.PF):
        particles = pf.ParticleFilter(
            system, particles=filt.particles, seeds=noise.seeds or range(B), horizon=T,
            mean0=mean0.to(dtype), cov0=cov0.to(dtype), stream=pf.LOOP_STREAM,
            key="filter.particles")
        eta[0] = _particle_eta(particles)
        y_in = torch.empty(T, B, system.output_dim, dtype=dtype)
        y_hat = torch.empty_like(y_in)
        S = torch.empty(T, B, system.output_dim, system.output_dim, dtype=dtype)
    else:
        eta[0] = info_state.encode(mean0.to(dtype), cov0.to(dtype)).T
    compiled = use_compiled(system, B, T, compile) and particles is None
    steps = range(T)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="closed loop", unit="step", leave=False)
    needs_x = getattr(policy, "needs_true_state", False)
    diverged = torch.full((B,), -1, dtype=torch.long)
    placeholder = _placeholder_eta(n, dtype)
    policy_seconds = torch.empty(T, dtype=torch.float64)
    if callable(getattr(policy, "reset", None)):
        policy.reset()
    for k in steps:
        mean_k, cov_k = info_state.decode_unchecked(eta[k].T)
        start = time.perf_counter()
        u = policy(mean_k, cov_k, true_state=x[k].T) if needs_x else policy(mean_k, cov_k)
        policy_seconds[k] = time.perf_counter() - start
        if not isinstance(u, Tensor) or u.shape != (B, m):
            got = tuple(u.shape) if isinstance(u, Tensor) else type(u).__name__
            raise ShapeError(f"policy returned {got}, expected a tensor of shape {(B, m)}")
        u_all[k] = u.T
        if particles is None:
            (x[k + 1], eta[k + 1], mean_filt[k]), compiled = run_kernel(
                system, filt, "measured", compiled, compile, x[k], eta[k], u_all[k], noise.w[k],
                noise.v[k]
            )
        else:
            u_k = u_all[k].T  # the policy's input in the system's dtype
            x[k + 1], y_in[k] = _plant_step(system, x[k].T, u_k, noise, k)
            filtered, (y_hat[k], S[k]) = particles.update_predict(u_k, y_in[k], innovation=True)
            mean_filt[k] = filtered.T
            eta[k + 1] = _particle_eta(particles)
        ok = (torch.isfinite(eta[k + 1]).all(0) & torch.isfinite(x[k + 1]).all(0)
              & torch.isfinite(u_all[k]).all(0))
        if not bool(ok.all()):
            newly = ~ok & (diverged < 0)
            diverged[newly] = k + 1
            # Park diverged runs on a harmless finite state so that the batch goes on;
            # their records are blanked to NaN below.
            eta[k + 1][:, ~ok] = placeholder
            x[k + 1][:, ~ok] = 0.0
    if particles is None:
        # the measurements, as the kernel formed them (y_k = h(x_k, u_k) + v_k), for the
        # innovation metrics: recomputed for all steps at once rather than carried out of the
        # fused step
        xs = x[:T].permute(0, 2, 1).reshape(T * B, n)
        us = u_all.permute(0, 2, 1).reshape(T * B, m)
        vs = noise.v.permute(0, 2, 1).reshape(T * B, -1)
        if noise.v_standard:
            vs = scale_measurement_noise(system, torch.nan_to_num(xs), torch.nan_to_num(us), vs)
        y = (system.h(xs, us) + vs).reshape(T, B, -1).permute(1, 0, 2)
    else:
        y = y_in.permute(1, 0, 2)
    innovation = None if particles is None else (y_hat.permute(1, 0, 2), S.permute(1, 0, 2, 3))
    for b in (diverged >= 0).nonzero().flatten().tolist():
        s = int(diverged[b])
        eta[s:, :, b] = float("nan")
        x[s:, :, b] = float("nan")
        mean_filt[s - 1 :, :, b] = float("nan")
        u_all[s - 1 :, :, b] = float("nan")
        y[b, s - 1 :] = float("nan")
        for part in innovation or ():
            part[b, s - 1 :] = float("nan")
    return ClosedLoop(
        x=x.permute(2, 0, 1), eta=eta.permute(2, 0, 1), mean_filt=mean_filt.permute(2, 0, 1),
        u=u_all.permute(2, 0, 1), y=y, diverged=diverged, filter=filt,
        policy_seconds=policy_seconds, innovation=innovation,
    )


def _plant_step(system: System, x: Tensor, u: Tensor, noise: Noise, k: int):
    """x_k (B, n), u_k (B, m) -> (x_{k+1} (n, B), y_k (B, p)) with step k of ``noise``: the
    plant the fused kernels step, for a filter outside them."""
    v = noise.v[k].T
    if noise.v_standard:
        v = scale_measurement_noise(system, x, u, v)
    return (system.f(x, u) + noise.w[k].T).T, system.h(x, u) + v


def _particle_eta(particles: pf.ParticleFilter) -> Tensor:
    """η (d, B) of the particles' moments; NaN where their covariance is not positive definite
    (the loop marks those runs diverged)."""
    return info_state.encode_unchecked(*particles.moments()).T


def _placeholder_eta(n: int, dtype) -> Tensor:
    """η of (zero mean, identity covariance), (d, 1): where diverged runs are parked."""
    eye = torch.eye(n, dtype=dtype)
    return info_state.encode(torch.zeros(1, n, dtype=dtype), eye[None]).T
