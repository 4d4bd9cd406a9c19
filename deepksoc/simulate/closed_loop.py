"""Measured mode (Fig. 2): the true plant with its noise, the filter on the real measurements,
and a policy u_k = policy(x_{k|k-1}, Σ_{k|k-1}), every trajectory of the batch stepped together."""

from __future__ import annotations

import functools
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import Tensor

from deepksoc import _linalg, checks, filters, info_state
from deepksoc.errors import ConfigError, ShapeError
from deepksoc.simulate import kernel_cache as packages
from deepksoc.simulate.kernels import CompileMode, fresh_buffer, run_kernel, use_compiled
from deepksoc.simulate.noise import Noise, scale_measurement_noise
from deepksoc.simulate.policy import as_policy
from deepksoc.simulate.transitions import measurement
from deepksoc.systems.base import System


@dataclass
class ClosedLoop:
    """Measured-mode trajectories, batch first.

    x (B, T+1, n) true state; eta (B, T+1, d) the belief each decision read, (x_{k|k-1},
    Σ_{k|k-1}) (under current timing (x_{k|k}, Σ_{k|k}), :mod:`deepksoc.filters`);
    mean_filt (B, T, n) x_{k|k}; u (B, T, m); y (B, T, p) the measurements the filter
    received (current timing: y of step k is y_{k+1}, taken after u_k); diverged (B,) first
    step at which the filter or plant became non-finite / non-PD, -1 where it never did;
    filter the filter that ran; policy_seconds (T,) the wall time of the policy's call at each
    step, for the whole batch.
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
    # (B,) the steps at which the policy fell back (Policy.fallbacks); None: it has no fallback
    fallbacks: Tensor | None = None

    @property
    def mean(self) -> Tensor:
        return self.eta[..., : self.x.shape[-1]]

    @functools.cached_property
    def cov(self) -> Tensor:
        """Σ_{k|k-1} (B, T+1, n, n), decoded once."""
        return info_state.decode(torch.nan_to_num(self.eta))[1]

    @property
    def mean_rows(self) -> list[Tensor]:
        """x_{k|k-1} as n coordinates, each (T+1, B) (views of the time-major records)."""
        return [self.eta[..., i].T for i in range(self.x.shape[-1])]

    @functools.cached_property
    def cov_entries(self) -> dict[tuple[int, int], Tensor]:
        """Σ_{k|k-1}'s lower triangle, entry (i, j) (i ≥ j) a (T+1, B) tensor: Σ = LLᵀ from η's
        vech(L), entry by entry (the metrics read Σ this way; NaN where the run diverged)."""
        n = self.x.shape[-1]
        rows, cols = _linalg.vech_indices(n)
        low = {(i, j): self.eta[..., n + t].T for t, (i, j) in enumerate(zip(rows, cols))}
        return {(i, j): _linalg.ordered_sum(low[i, k] * low[j, k] for k in range(j + 1))
                for i in range(n) for j in range(i + 1)}

    @property
    def innovation(self) -> tuple[Tensor, Tensor]:
        """The running filter's predicted measurement ŷ_k (B, T, p) and innovation covariance
        S_k (B, T, p, p) at every step (NaN-free: diverged steps hold placeholders)."""
        y_hat, S = self.innovation_by_step
        return y_hat.transpose(0, 1), S.transpose(0, 1)

    @functools.cached_property
    def innovation_by_step(self) -> tuple[Tensor, Tensor]:
        """:attr:`innovation` time-major, ŷ_k (T, B, p) and S_k (T, B, p, p), as it is computed
        (the metrics read it step by step)."""
        if self.recorded_innovation is not None:
            y_hat, S = (torch.nan_to_num(t) for t in self.recorded_innovation)
            return y_hat.transpose(0, 1), S.transpose(0, 1)
        B, N, m = self.u.shape
        n = self.x.shape[-1]
        mean = torch.stack([r[:N] for r in self.mean_rows], -1).view(N * B, n)
        c = self.cov_entries
        cov = torch.stack([c[max(i, j), min(i, j)][:N] for i in range(n) for j in range(n)],
                          -1).view(N * B, n, n)
        belief = self.filter.start(self.system, torch.nan_to_num(mean), torch.nan_to_num(cov))
        u = torch.nan_to_num(self.u.transpose(0, 1)).reshape(N * B, m)
        if self.filter.timing == "current":  # y of step k is y_{k+1}: predicted with u_k first
            belief = self.filter.predict(self.system, belief, u)
        y_hat, S = self.filter.innovation(self.system, belief, u)
        return y_hat.reshape(N, B, -1), S.reshape(N, B, *S.shape[-2:])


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
    kernel_cache: str | os.PathLike | None = None,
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
            belief (its :meth:`~deepksoc.simulate.policy.Policy.affine_gain`) inside the fused step,
            so the loop does not return to Python between the policy and the filter; its
            ``policy_seconds`` are then those of the policy's own call, timed on the run's
            final beliefs. False: call the policy every step (the same results to rounding:
            the policy there re-encodes η from (x, Σ)).
        kernel_cache: a directory where compiled closed-loop kernels are kept as packages
            (:mod:`~deepksoc.simulate.kernel_cache`): built there once (about a minute each),
            loaded by every later process in milliseconds, the same results bit for bit.
    Returns:
        :class:`ClosedLoop`. Trajectories that diverge are not raised on: ``.diverged``
        holds their first bad step and their records are NaN from then on, so an
        evaluator reports them instead of folding NaN into statistics. The other
        trajectories of the batch are unaffected.
    """
    return closed_loops(system, {"policy": policy}, noise, mean0=mean0, cov0=cov0, filter=filter,
                        compile=compile, progress=progress, divergence_bound=divergence_bound,
                        fuse=fuse, kernel_cache=kernel_cache)["policy"]


def closed_loops(system: System, policies: dict, noise: Noise, *,
                 mean0: Tensor | None = None, cov0: Tensor | None = None,
                 filter: filters.BeliefFilter = filters.PAPER_FILTER,
                 compile: CompileMode = "auto", progress: bool = False,
                 divergence_bound: float | None = None, fuse: bool = True,
                 kernel_cache: str | os.PathLike | None = None) -> dict[str, ClosedLoop]:
    """:func:`closed_loop` of every policy of ``policies`` (name -> policy) on the same
    ``noise`` (common random numbers), one :class:`ClosedLoop` per name.

    The policies that fuse (``fuse``, a Gaussian filter, a readout) run as one batch, each on
    its own copy of the seeds, so that one kernel call per step serves all of them (the call,
    not the arithmetic, is most of a step at a thousand seeds); every other policy runs alone.
    A trajectory's numbers do not depend on which policies ran beside it."""
    policies = {name: as_policy(p) for name, p in policies.items()}
    filt = filters.require(filter)
    cache = packages.directory(kernel_cache, "kernel_cache")
    if divergence_bound is not None:
        checks.finite_number("divergence_bound", divergence_bound, minimum=0.0, strict=True)
    n = system.state_dim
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
    mean0, cov0 = mean0.to(system.dtype), cov0.to(system.dtype)
    readouts = {}
    for name, policy in policies.items():
        policy.reset()
        readout = policy.affine_gain() if fuse and filt.gaussian else None
        if readout is None:
            policy.prepare(mean0, cov0)
        if readout is not None:
            width = info_state.eta_dim(n) + n + 1
            readouts[name] = _checked_gain(readout, width, system.input_dim).to(system.dtype)
    runs = _fused_runs(system, filt, policies, readouts, noise, mean0, cov0, compile, progress,
                       divergence_bound, cache) if readouts else {}
    for name, policy in policies.items():
        if name not in readouts:
            runs[name] = _called_run(system, filt, policy, noise, mean0, cov0, compile, progress,
                                     divergence_bound, cache)
    return {name: runs[name] for name in policies}


# Vectorised CPU loops take a batch in blocks of this many doubles and its remainder one by one
# (without fused multiply-adds), so a trajectory's last bits would depend on where it sits in
# the batch; padded to whole blocks, every trajectory sits in a block at the offset it has
# alone, and its numbers are those of any batch it runs in (below the size at which threads
# split a loop, at arbitrary offsets: there, to rounding).
_LANES = 8


def _padded(noise: Noise, mean0: Tensor, cov0: Tensor, parts: int):
    """``parts`` copies of the run's seeds (noise, prior), each padded to whole blocks of
    :data:`_LANES` with copies of trajectory 0 (finite, and diverging only with it)."""
    B = noise.w.shape[-1]
    cols = torch.cat([torch.arange(B), torch.zeros(-B % _LANES, dtype=torch.long)]).repeat(parts)
    if len(cols) == B:
        return noise, mean0, cov0
    return (Noise(x0=noise.x0[cols], w=noise.w[..., cols], v=noise.v[..., cols],
                  v_standard=noise.v_standard, seeds=None),
            mean0[cols], cov0[cols])


def _buffers(system: System, T: int, B: int):
    """The time-major records (x, η, x_{k|k}, u) of a run of B trajectories of T steps."""
    n, m, dtype = system.state_dim, system.input_dim, system.dtype
    return (fresh_buffer((T + 1, n, B), dtype), fresh_buffer((T + 1, info_state.eta_dim(n), B), dtype),
            fresh_buffer((T, n, B), dtype), fresh_buffer((T, m, B), dtype))


def _steps(T: int, progress: bool):
    if not progress:
        return range(T)
    from tqdm.auto import tqdm

    return tqdm(range(T), desc="closed loop", unit="step", leave=False)


def _called_run(system, filt, policy, noise, mean0, cov0, compile_mode, progress,
                divergence_bound, cache) -> ClosedLoop:
    """The loop that calls the policy between steps, checking every step."""
    n, m = system.state_dim, system.input_dim
    T, _, B = noise.w.shape
    # the fast path: a Gaussian filter's step fused with the plant's; else the protocol's
    if filt.gaussian:
        noise, mean0, cov0 = _padded(noise, mean0, cov0, parts=1)
        stepper = _KernelStep(system, filt, noise, compile_mode, cache)
    else:
        stepper = _BeliefStep(system, filt, noise, mean0, cov0, compile_mode)
    width = noise.w.shape[-1]
    x, eta, mean_filt, u_all = _buffers(system, T, width)
    x[0] = noise.x0.T
    eta[0] = stepper.first_eta(mean0, cov0)
    diverged = torch.full((width,), -1, dtype=torch.long)
    placeholder = _placeholder_eta(n, system.dtype)
    policy_seconds = torch.empty(T, dtype=torch.float64)
    for k in _steps(T, progress):
        mean_k, cov_k = info_state.decode_unchecked(eta[k][:, :B].T)
        start = time.perf_counter()
        if policy.needs_true_state:
            u = policy(mean_k, cov_k, true_state=x[k][:, :B].T)
        else:
            u = policy(mean_k, cov_k)
        policy_seconds[k] = time.perf_counter() - start
        if not isinstance(u, Tensor) or u.shape != (B, m):
            got = tuple(u.shape) if isinstance(u, Tensor) else type(u).__name__
            raise ShapeError(f"policy returned {got}, expected a tensor of shape {(B, m)}")
        u_all[k, :, :B] = u.T
        u_all[k, :, B:] = u.T[:, :1]  # the padding repeats trajectory 0 (see _padded)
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
    run = _recorded(system, filt, stepper, x, eta, mean_filt, u_all, diverged,
                    [policy_seconds], B)[0]
    counts = policy.fallbacks()
    run.fallbacks = None if counts is None else counts[:B].clone()
    return run


def _fused_runs(system, filt, policies, gains, noise, mean0, cov0, compile_mode, progress,
                divergence_bound, cache) -> dict[str, ClosedLoop]:
    """Every policy of ``gains`` (name -> K) on its own copy of the seeds, one batch, the
    policy inside the fused step; no check between steps (an affine policy of one trajectory
    never sees another's, so a diverged run may go on as it is): found after the loop."""
    names = list(gains)
    P = len(names)
    T, _, B = noise.w.shape
    noise, mean0, cov0 = _padded(noise, mean0, cov0, parts=P)
    stride = noise.w.shape[-1] // P
    x, eta, mean_filt, u_all = _buffers(system, T, P * stride)
    x[0] = noise.x0.T
    stepper = _KernelStep(system, filt, noise, compile_mode, cache)
    eta[0] = stepper.first_eta(mean0, cov0)
    # the gains as a table (m, width, columns) and each trajectory's column; at least two
    # columns: a dimension of size 1 would be specialised, and one compiled step serves any
    table = torch.stack([gains[name] for name in names] * (2 if P == 1 else 1), -1)
    column = torch.arange(P).repeat_interleave(stride)
    for k in _steps(T, progress):
        x[k + 1], eta[k + 1], mean_filt[k], u_all[k] = stepper.with_policy(
            k, x[k], eta[k], table, column)
    diverged = _first_bad_steps(x, eta, u_all, divergence_bound)
    seconds = []
    for part, name in enumerate(names):
        cols = slice(part * stride, part * stride + B)
        seconds.append(torch.full((T,), _policy_call_seconds(policies[name], eta[T][:, cols],
                                                             x[T][:, cols]), dtype=torch.float64))
    runs = _recorded(system, filt, stepper, x, eta, mean_filt, u_all, diverged, seconds, B)
    return dict(zip(names, runs, strict=True))


def _recorded(system, filt, stepper, x, eta, mean_filt, u_all, diverged,
              policy_seconds: list[Tensor], B: int) -> list[ClosedLoop]:
    """The runs' records, NaN from each diverged run's first bad step on: one run per entry of
    ``policy_seconds`` (each policy's (T,) call times), of B trajectories each, the head of its
    equal share of the batch (the fused policies, each on its padded copy of the seeds)."""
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
    stride = x.shape[-1] // len(policy_seconds)
    out = []
    for part, seconds in enumerate(policy_seconds):
        b = slice(part * stride, part * stride + B)
        out.append(ClosedLoop(
            x=x.permute(2, 0, 1)[b], eta=eta.permute(2, 0, 1)[b],
            mean_filt=mean_filt.permute(2, 0, 1)[b], u=u_all.permute(2, 0, 1)[b], y=y[b],
            diverged=diverged[b], filter=filt, policy_seconds=seconds, system=system,
            recorded_innovation=None if innovation is None else tuple(t[b] for t in innovation)))
    return out


class _KernelStep:
    """A Gaussian filter and the plant in one kernel per step (compiled where it pays), η in
    and out: (x_k, η_k, u_k) (batch last) -> (x_{k+1}, η_{k+1}, x_{k|k})."""

    def __init__(self, system: System, filt, noise: Noise, compile_mode: CompileMode,
                 cache: Path | None):
        T, _, B = noise.w.shape
        self.system, self.filt, self.noise, self.compile_mode = system, filt, noise, compile_mode
        self.compiled = use_compiled(system, B, T, compile_mode)
        self.cache = cache
        p = system.output_dim  # the update's ŷ and S of every step, as the kernel made them
        self.y_hat = torch.empty(T, p, B, dtype=system.dtype)
        self.S = torch.empty(T, p, p, B, dtype=system.dtype)

    def first_eta(self, mean0: Tensor, cov0: Tensor) -> Tensor:
        return info_state.encode(mean0, cov0).T

    def __call__(self, k: int, x_k: Tensor, eta_k: Tensor, u_k: Tensor):
        out, self.compiled = run_kernel(self.system, self.filt, "measured", self.compiled,
                                        self.compile_mode, x_k, eta_k, u_k, self.noise.w[k],
                                        self.noise.v[k], cache=self.cache)
        x_next, eta_next, mean_filt, self.y_hat[k], self.S[k] = out
        return x_next, eta_next, mean_filt

    def with_policy(self, k: int, x_k: Tensor, eta_k: Tensor, table: Tensor, column: Tensor):
        """The step with affine policies inside, trajectory b's gain ``table[..., column[b]]``
        (m, d + n + 1): (x_{k+1}, η_{k+1}, x_{k|k}, u_k)."""
        out, self.compiled = run_kernel(self.system, self.filt, "measured_policy", self.compiled,
                                        self.compile_mode, x_k, eta_k, table, column,
                                        self.noise.w[k], self.noise.v[k], cache=self.cache)
        x_next, eta_next, mean_filt, self.y_hat[k], self.S[k], u = out
        return x_next, eta_next, mean_filt, u

    def measurements(self, x: Tensor, u_all: Tensor):
        """y_k = h(x_k, u_k) + v_k (B, T, p) as the kernel formed them (current timing: the
        measurement of step k at x_{k+1}), recomputed for all steps at once rather than carried
        out of the fused step, and the kernel's ŷ_k (B, T, p) and S_k (B, T, p, p)."""
        system, noise = self.system, self.noise
        T, n, B = x.shape[0] - 1, x.shape[1], x.shape[2]
        measured = x[1:] if self.filt.timing == "current" else x[:T]
        xs = measured.permute(0, 2, 1).reshape(T * B, n)
        us = u_all.permute(0, 2, 1).reshape(T * B, -1)
        vs = noise.v.permute(0, 2, 1).reshape(T * B, -1)
        if noise.v_standard:
            vs = scale_measurement_noise(system, torch.nan_to_num(xs), torch.nan_to_num(us), vs)
        return ((system.h(xs, us) + vs).reshape(T, B, -1).permute(1, 0, 2),
                (self.y_hat.permute(2, 0, 1), self.S.permute(3, 0, 1, 2)))


class _BeliefStep:
    """Any filter through the belief-filter protocol: the plant's step, the filter's update
    with y_k and prediction with u_k; its innovation recorded as the loop goes."""

    def __init__(self, system: System, filt, noise: Noise, mean0: Tensor, cov0: Tensor,
                 compile_mode: CompileMode):
        T, _, B = noise.w.shape
        p = system.output_dim
        self.system, self.filt, self.noise = system, filt, noise
        self.belief = filt.start(system, mean0, cov0, seeds=noise.seeds or range(B), horizon=T,
                                 compile=compile_mode)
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
        x_next, self.y[k] = _plant_step(system, x_k.T, u, self.noise, k, filt.timing)
        self.belief, filtered, (self.y_hat[k], self.S[k]) = filt.advance(
            system, self.belief, u, self.y[k])
        return x_next, self._eta(), filtered.T

    def measurements(self, x: Tensor, u_all: Tensor):
        return self.y.permute(1, 0, 2), (self.y_hat.permute(1, 0, 2), self.S.permute(1, 0, 2, 3))


def _plant_step(system: System, x: Tensor, u: Tensor, noise: Noise, k: int, timing: str):
    """x_k (B, n), u_k (B, m) -> (x_{k+1} (n, B), the measurement (B, p)) with step k of
    ``noise``: the plant the fused kernels step, for a filter outside them. The measurement is
    y_k, or under current timing y_{k+1} = h(x_{k+1}, u_k) + v_k."""
    x_next = system.f(x, u) + noise.w[k].T
    return x_next.T, measurement(system, x_next if timing == "current" else x, u, noise.v[k].T)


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
    ``repeats``), on the beliefs the run ended with (a diverged run's parked on the placeholder:
    the timing must not fail on a policy that checks its input)."""
    bad = ~(torch.isfinite(eta_t).all(0) & torch.isfinite(x_t).all(0))
    if bool(bad.any()):
        eta_t, x_t = eta_t.clone(), x_t.clone()
        eta_t[:, bad] = _placeholder_eta(x_t.shape[0], eta_t.dtype)
        x_t[:, bad] = 0.0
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
