"""Measured mode (Fig. 2): the true plant with its noise, the filter on the real measurements,
and a policy u_k = policy(x_{k|k-1}, Σ_{k|k-1}), every trajectory of the batch stepped together."""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import torch
from torch import Tensor

from deepksoc import checks, filters, info_state
from deepksoc.errors import ConfigError, ShapeError
from deepksoc.simulate.kernels import CompileMode, fresh_buffer, run_kernel, use_compiled
from deepksoc.simulate.noise import Noise, scale_measurement_noise
from deepksoc.simulate.policy import as_policy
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
    filter: filters.BeliefFilter
    policy_seconds: Tensor
    system: System
    # (ŷ_k, S_k) recorded in the loop where the belief is not its moments (the particle
    # filter's); otherwise computed from η on first use (:attr:`innovation`)
    recorded_innovation: tuple[Tensor, Tensor] | None = field(default=None, repr=False)

    @property
    def mean(self) -> Tensor:
        return self.eta[..., : self.x.shape[-1]]

    @functools.cached_property
    def cov(self) -> Tensor:
        """Σ_{k|k-1} (B, T+1, n, n), decoded once (every metric reads it)."""
        return info_state.decode(torch.nan_to_num(self.eta))[1]

    @functools.cached_property
    def innovation(self) -> tuple[Tensor, Tensor]:
        """The running filter's predicted measurement ŷ_k (B, T, p) and innovation covariance
        S_k (B, T, p, p) at every step (NaN-free: diverged steps hold placeholders)."""
        if self.recorded_innovation is not None:
            return tuple(torch.nan_to_num(t) for t in self.recorded_innovation)
        B, N, m = self.u.shape
        n = self.x.shape[-1]
        belief = self.filter.start(self.system, self.mean[:, :N].reshape(-1, n),
                                   self.cov[:, :N].reshape(-1, n, n))
        y_hat, S = self.filter.innovation(self.system, belief,
                                          torch.nan_to_num(self.u).reshape(-1, m))
        return y_hat.reshape(B, N, -1), S.reshape(B, N, *S.shape[-2:])


def closed_loop(
    system: System,
    policy,
    noise: Noise,
    *,
    mean0: Tensor | None = None,
    cov0: Tensor | None = None,
    filter: filters.BeliefFilter = filters.PAPER_FILTER,
    compile: CompileMode = "auto",
    progress: bool = False,
    divergence_bound: float | None = None,
    fuse: bool = True,
) -> ClosedLoop:
    """Run the true plant and the filter on real measurements under ``policy`` (Fig. 2).

    The policy (a :class:`~deepksoc.simulate.policy.Policy`, or a function (mean, cov) -> u)
    is reset first. At step k: u_k = policy(x_{k|k-1}, Σ_{k|k-1}) (a policy that
    ``needs_true_state`` also receives ``true_state=x_k``); y_k = h(x_k, u_k) + v_k; the filter
    updates with y_k and predicts with u_k; x_{k+1} = f(x_k, u_k) + w_k.

    Args:
        noise: from :func:`sample_noise`; reuse it across policies for common random numbers.
        mean0, cov0: the filter's prior, (B, n) and (B, n, n); the system's by default.
        filter: the filter in the loop (:mod:`deepksoc.filters`). A Gaussian filter is stepped
            with the plant by one fused kernel per step; any other (the particle filter) through
            the belief-filter protocol, its draws per seed from ``noise.seeds`` (0 … B−1 for
            noise from one generator).
        divergence_bound: a trajectory whose true state or estimate has an entry beyond ±this
            counts as diverged from that step on, like one that became non-finite (a run that
            grows without bound is no result; None: only non-finite ones).
        fuse: with a Gaussian filter, compute a policy that is affine in a feature of the
            belief (its :meth:`~deepksoc.simulate.policy.Policy.readout`) inside the fused step,
            so the loop does not return to Python between the policy and the filter; its
            ``policy_seconds`` are then those of the policy's own call, timed on the run's
            final beliefs. False: call the policy every step (the same results to rounding:
            the policy there re-encodes η from (x, Σ)).
    Returns:
        :class:`ClosedLoop`. Trajectories that diverge are not raised on: ``.diverged``
        holds their first bad step and their records are NaN from then on, so an
        evaluator reports them instead of folding NaN into statistics. The other
        trajectories of the batch are unaffected.
    """
    policy = as_policy(policy)
    filt = filters.require(filter)
    if divergence_bound is not None:
        checks.finite_number("divergence_bound", divergence_bound, minimum=0.0, strict=True)
    n, m, dtype = system.state_dim, system.input_dim, system.dtype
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
    eta = fresh_buffer((T + 1, info_state.eta_dim(n), B), dtype)
    x = fresh_buffer((T + 1, n, B), dtype)
    mean_filt = fresh_buffer((T, n, B), dtype)
    u_all = fresh_buffer((T, m, B), dtype)
    x[0] = noise.x0.T
    mean0, cov0 = mean0.to(dtype), cov0.to(dtype)
    # the fast path: a Gaussian filter's step fused with the plant's; else the protocol's
    stepper = (_KernelStep(system, filt, noise, compile) if filt.gaussian
               else _BeliefStep(system, filt, noise, mean0, cov0))
    eta[0] = stepper.first_eta(mean0, cov0)
    steps = range(T)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="closed loop", unit="step", leave=False)
    diverged = torch.full((B,), -1, dtype=torch.long)
    placeholder = _placeholder_eta(n, dtype)
    policy_seconds = torch.empty(T, dtype=torch.float64)
    policy.reset()
    readout = policy.readout() if fuse and filt.gaussian else None
    if readout is not None:
        k_t = _checked_gain(readout, info_state.eta_dim(n) + n + 1, m).to(dtype)[..., None]
    for k in steps:
        if readout is not None:
            # no check between fused steps: an affine policy of one trajectory never sees
            # another's, so a diverged run may go on as it is; found after the loop
            x[k + 1], eta[k + 1], mean_filt[k], u_all[k] = stepper.with_policy(
                k, x[k], eta[k], k_t)
            continue
        mean_k, cov_k = info_state.decode_unchecked(eta[k].T)
        start = time.perf_counter()
        if policy.needs_true_state:
            u = policy(mean_k, cov_k, true_state=x[k].T)
        else:
            u = policy(mean_k, cov_k)
        policy_seconds[k] = time.perf_counter() - start
        if not isinstance(u, Tensor) or u.shape != (B, m):
            got = tuple(u.shape) if isinstance(u, Tensor) else type(u).__name__
            raise ShapeError(f"policy returned {got}, expected a tensor of shape {(B, m)}")
        u_all[k] = u.T
        x[k + 1], eta[k + 1], mean_filt[k] = stepper(k, x[k], eta[k], u_all[k])
        ok = (torch.isfinite(eta[k + 1]).all(0) & torch.isfinite(x[k + 1]).all(0)
              & torch.isfinite(u_all[k]).all(0))
        if divergence_bound is not None:
            ok &= ((x[k + 1].abs() <= divergence_bound).all(0)
                   & (eta[k + 1][:n].abs() <= divergence_bound).all(0))
        if not bool(ok.all()):
            newly = ~ok & (diverged < 0)
            diverged[newly] = k + 1
            # Park diverged runs on a harmless finite state so that the batch goes on;
            # their records are blanked to NaN below.
            eta[k + 1][:, ~ok] = placeholder
            x[k + 1][:, ~ok] = 0.0
    if readout is not None:
        diverged = _first_bad_steps(x, eta, u_all, divergence_bound)
        policy_seconds[:] = _policy_call_seconds(policy, eta[T], x[T])
    y, innovation = stepper.measurements(x, u_all)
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
        policy_seconds=policy_seconds, system=system, recorded_innovation=innovation,
    )


class _KernelStep:
    """A Gaussian filter and the plant in one kernel per step (compiled where it pays), η in
    and out: (x_k, η_k, u_k) (batch last) -> (x_{k+1}, η_{k+1}, x_{k|k})."""

    def __init__(self, system: System, filt, noise: Noise, compile_mode: CompileMode):
        T, _, B = noise.w.shape
        self.system, self.filt, self.noise, self.compile_mode = system, filt, noise, compile_mode
        self.compiled = use_compiled(system, B, T, compile_mode)

    def first_eta(self, mean0: Tensor, cov0: Tensor) -> Tensor:
        return info_state.encode(mean0, cov0).T

    def __call__(self, k: int, x_k: Tensor, eta_k: Tensor, u_k: Tensor):
        out, self.compiled = run_kernel(self.system, self.filt, "measured", self.compiled,
                                        self.compile_mode, x_k, eta_k, u_k, self.noise.w[k],
                                        self.noise.v[k])
        return out

    def with_policy(self, k: int, x_k: Tensor, eta_k: Tensor, k_t: Tensor):
        """The step with an affine policy inside, its gain ``k_t`` (m, d + n + 1, 1):
        (x_{k+1}, η_{k+1}, x_{k|k}, u_k)."""
        out, self.compiled = run_kernel(self.system, self.filt, "measured_policy", self.compiled,
                                        self.compile_mode, x_k, eta_k, k_t, self.noise.w[k],
                                        self.noise.v[k])
        return out

    def measurements(self, x: Tensor, u_all: Tensor):
        """y_k = h(x_k, u_k) + v_k (B, T, p) as the kernel formed them, recomputed for all steps
        at once rather than carried out of the fused step; the innovation is η's."""
        system, noise = self.system, self.noise
        T, n, B = x.shape[0] - 1, x.shape[1], x.shape[2]
        xs = x[:T].permute(0, 2, 1).reshape(T * B, n)
        us = u_all.permute(0, 2, 1).reshape(T * B, -1)
        vs = noise.v.permute(0, 2, 1).reshape(T * B, -1)
        if noise.v_standard:
            vs = scale_measurement_noise(system, torch.nan_to_num(xs), torch.nan_to_num(us), vs)
        return (system.h(xs, us) + vs).reshape(T, B, -1).permute(1, 0, 2), None


class _BeliefStep:
    """Any filter through the belief-filter protocol: the plant's step, the filter's update
    with y_k and prediction with u_k; its innovation recorded as the loop goes."""

    def __init__(self, system: System, filt, noise: Noise, mean0: Tensor, cov0: Tensor):
        T, _, B = noise.w.shape
        p = system.output_dim
        self.system, self.filt, self.noise = system, filt, noise
        self.belief = filt.start(system, mean0, cov0, seeds=noise.seeds or range(B), horizon=T)
        self.y = torch.empty(T, B, p, dtype=system.dtype)
        self.y_hat = torch.empty_like(self.y)
        self.S = torch.empty(T, B, p, p, dtype=system.dtype)

    def first_eta(self, mean0: Tensor, cov0: Tensor) -> Tensor:
        return self._eta()

    def _eta(self) -> Tensor:
        """η (d, B) of the belief's moments; NaN where their covariance is not positive
        definite (the loop marks those runs diverged)."""
        return info_state.encode_unchecked(*self.filt.moments(self.belief)).T

    def __call__(self, k: int, x_k: Tensor, eta_k: Tensor, u_k: Tensor):
        system, filt = self.system, self.filt
        u = u_k.T  # the policy's input in the system's dtype, batch first
        self.y_hat[k], self.S[k] = filt.innovation(system, self.belief, u)
        x_next, self.y[k] = _plant_step(system, x_k.T, u, self.noise, k)
        self.belief, filtered = filt.update(system, self.belief, u, self.y[k])
        self.belief = filt.predict(system, self.belief, u)
        return x_next, self._eta(), filtered.T

    def measurements(self, x: Tensor, u_all: Tensor):
        return self.y.permute(1, 0, 2), (self.y_hat.permute(1, 0, 2), self.S.permute(1, 0, 2, 3))


def _plant_step(system: System, x: Tensor, u: Tensor, noise: Noise, k: int):
    """x_k (B, n), u_k (B, m) -> (x_{k+1} (n, B), y_k (B, p)) with step k of ``noise``: the
    plant the fused kernels step, for a filter outside them."""
    v = noise.v[k].T
    if noise.v_standard:
        v = scale_measurement_noise(system, x, u, v)
    return (system.f(x, u) + noise.w[k].T).T, system.h(x, u) + v


def _checked_gain(readout, width: int, m: int) -> Tensor:
    """The readout's K, which must be (m, d + n + 1)."""
    K = readout.K
    if K.dim() != 2 or tuple(K.shape) != (m, width):
        raise ShapeError(f"policy readout: K has shape {tuple(K.shape)}, expected {(m, width)} "
                         f"(the system's inputs x [η; x; 1])")
    return K


def _first_bad_steps(x: Tensor, eta: Tensor, u_all: Tensor, bound: float | None) -> Tensor:
    """(B,) the first step k + 1 at which a run's x_{k+1}, η_{k+1} or u_k is non-finite, or its
    state or estimate passes ±``bound``; -1 where none: the per-step test of the unfused loop,
    over the whole run at once."""
    n = x.shape[1]
    # a column's sum is non-finite where an entry is (or where finite entries overflow: those
    # few columns are looked at entry by entry); one contiguous pass instead of a boolean copy
    total = eta[1:].sum(1) + x[1:].sum(1) + u_all.sum(1)  # (T, B)
    bad = ~torch.isfinite(total)
    if bool(bad.any()):
        k, b = bad.nonzero(as_tuple=True)
        bad[k, b] = ~(torch.isfinite(eta[k + 1, :, b]).all(-1) & torch.isfinite(x[k + 1, :, b]).all(-1)
                      & torch.isfinite(u_all[k, :, b]).all(-1))
    if bound is not None:
        bad |= (x[1:].abs() > bound).any(1) | (eta[1:, :n].abs() > bound).any(1)
    first = bad.to(torch.int8).argmax(0) + 1
    return torch.where(bad.any(0), first, torch.full_like(first, -1))


def _policy_call_seconds(policy, eta_t: Tensor, x_t: Tensor, repeats: int = 3) -> float:
    """A fused policy's online compute: its own call for the batch (the fastest of
    ``repeats``), on the beliefs the run ended with."""
    mean, cov = info_state.decode_unchecked(eta_t.T)
    kwargs = {"true_state": x_t.T} if policy.needs_true_state else {}
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        policy(mean, cov, **kwargs)
        best = min(best, time.perf_counter() - start)
    return best


def _placeholder_eta(n: int, dtype) -> Tensor:
    """η of (zero mean, identity covariance), (d, 1): where diverged runs are parked."""
    eye = torch.eye(n, dtype=dtype)
    return info_state.encode(torch.zeros(1, n, dtype=dtype), eye[None]).T
