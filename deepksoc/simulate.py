"""Batched rollouts of the eKF: certainty-equivalence datasets and closed-loop runs.

* :func:`rollout` — CE mode (eq. 9, zero innovation): the information state
  η = [x, vech(L)] evolves deterministically under a given input; this is the
  training data of every lifted model (Fig. 1).
* :func:`closed_loop` — measured mode (Fig. 2): the true plant with process and
  measurement noise, the eKF on the real measurements, and a policy
  u_k = policy(x_{k|k-1}, Σ_{k|k-1}).

All trajectories are stepped together. Randomness enters only through explicit
``torch.Generator`` objects, so a seed fixes a dataset bit for bit.

``python -m deepksoc.simulate`` (Hydra) writes a dataset under ``data/``.
"""

from __future__ import annotations

import functools
import warnings
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from deepksoc import _linalg, checks, ekf, info_state
from deepksoc.errors import ConfigError, FilterDivergenceError, ShapeError
from deepksoc.systems.base import System

CompileMode = bool | Literal["auto"]
# Below this many trajectory-steps the eager dense kernel finishes before compilation would.
AUTO_COMPILE_MIN_WORK = 500_000

Policy = Callable[[Tensor, Tensor], Tensor]


# -- input signals and initial-condition distributions (pluggable through `_target_`) --------
class GaussianInput:
    """White Gaussian input u_k ~ N(mean, std²), independent over time and entries."""

    def __init__(self, std: float = 0.2, mean: float = 0.0):
        if not std >= 0:
            raise ConfigError(f"input.std must be >= 0, got {std}")
        self.std, self.mean = float(std), float(mean)

    def sample(self, n_traj, horizon, input_dim, generator, dtype=torch.float64) -> Tensor:
        z = torch.randn(n_traj, horizon, input_dim, generator=generator, dtype=dtype)
        return self.mean + self.std * z


class UniformInput:
    """White uniform input u_k ~ U(low, high)."""

    def __init__(self, low: float = -1.0, high: float = 1.0):
        if not high > low:
            raise ConfigError(f"input: need high > low, got low={low}, high={high}")
        self.low, self.high = float(low), float(high)

    def sample(self, n_traj, horizon, input_dim, generator, dtype=torch.float64) -> Tensor:
        r = torch.rand(n_traj, horizon, input_dim, generator=generator, dtype=dtype)
        return self.low + (self.high - self.low) * r


class GaussianMean:
    """Initial filter means x0 ~ N(mean, std² I)."""

    def __init__(self, std: float = 1.0, mean: float | list[float] = 0.0):
        if not std >= 0:
            raise ConfigError(f"initial_mean.std must be >= 0, got {std}")
        self.std, self.mean = float(std), mean

    def sample(self, n_traj, state_dim, generator, dtype=torch.float64) -> Tensor:
        center = checks.as_tensor("initial_mean.mean", self.mean, dtype)
        z = torch.randn(n_traj, state_dim, generator=generator, dtype=dtype)
        return center + self.std * z


class DiagUniformCov:
    """Initial covariances Σ0 = diag(U(low, high)^n), the authors' diag(rand(3))."""

    def __init__(self, low: float = 0.0, high: float = 1.0):
        if not (0 <= low < high):
            raise ConfigError(f"initial_cov: need 0 <= low < high, got low={low}, high={high}")
        self.low, self.high = float(low), float(high)

    def sample(self, n_traj, state_dim, generator, dtype=torch.float64) -> Tensor:
        d = self.low + (self.high - self.low) * torch.rand(
            n_traj, state_dim, generator=generator, dtype=dtype
        )
        return torch.diag_embed(d)


class ScaledPriorCov:
    """Initial covariances Σ0 = s · Σ_{0|-1} of the system, s ~ U(low, high) per trajectory."""

    def __init__(self, low: float = 1.0, high: float = 1.0, prior=None):
        if not (0 < low <= high):
            raise ConfigError(f"initial_cov: need 0 < low <= high, got low={low}, high={high}")
        self.low, self.high = float(low), float(high)
        self.prior = prior

    def bind(self, system: System) -> ScaledPriorCov:
        self.prior = system.initial_cov
        return self

    def sample(self, n_traj, state_dim, generator, dtype=torch.float64) -> Tensor:
        if self.prior is None:
            raise ConfigError("ScaledPriorCov needs the system's prior: call .bind(system)")
        s = self.low + (self.high - self.low) * torch.rand(n_traj, generator=generator, dtype=dtype)
        return s[:, None, None] * self.prior.to(dtype)


# -- results ----------------------------------------------------------------------------------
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


@dataclass
class ClosedLoop:
    """Measured-mode trajectories, batch first.

    x (B, T+1, n) true state; eta (B, T+1, d) from (x_{k|k-1}, Σ_{k|k-1});
    mean_filt (B, T, n) x_{k|k}; u (B, T, m); diverged (B,) first step at which the
    filter or plant became non-finite / non-PD, -1 where it never did.
    """

    x: Tensor
    eta: Tensor
    mean_filt: Tensor
    u: Tensor
    diverged: Tensor

    @property
    def mean(self) -> Tensor:
        return self.eta[..., : self.x.shape[-1]]

    @property
    def cov(self) -> Tensor:
        return info_state.decode(torch.nan_to_num(self.eta))[1]


# -- kernels ----------------------------------------------------------------------------------
_KERNELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _kernel(system: System, which: str, compiled: bool):
    per_system = _KERNELS.setdefault(system, {})
    key = (which, compiled)
    if key not in per_system:
        fn = ekf.ce_eta_step_into if which == "ce" else ekf.measured_eta_step
        if compiled:
            per_system[key] = torch.compile(
                functools.partial(fn, _linalg.SCALAR, system), dynamic=True, fullgraph=True
            )
        else:
            per_system[key] = functools.partial(fn, _linalg.DENSE, system)
    return per_system[key]


def _use_compiled(system: System, work: int, compile: CompileMode) -> bool:
    unrollable = max(system.state_dim, system.output_dim) <= _linalg.UNROLL_MAX_DIM
    if compile == "auto":
        return unrollable and work >= AUTO_COMPILE_MIN_WORK
    if compile not in (True, False):
        raise ConfigError(f"compile must be True, False or 'auto', got {compile!r}")
    if compile and not unrollable:
        raise ConfigError(
            f"compile=True needs state and output dims <= {_linalg.UNROLL_MAX_DIM} "
            f"(got n={system.state_dim}, p={system.output_dim}); use compile=False"
        )
    return bool(compile)


def _run_kernel(system, which, compiled, compile_mode, *args):
    """Call the kernel; an 'auto' compile that fails falls back to eager with a warning."""
    try:
        return _kernel(system, which, compiled)(*args), compiled
    except Exception as exc:  # noqa: BLE001 - compiler failures come in many types
        if not compiled or compile_mode is True:
            raise
        warnings.warn(
            f"torch.compile failed ({type(exc).__name__}: {exc}); running the eager kernel. "
            f"Pass compile=False to silence this.",
            RuntimeWarning,
            stacklevel=3,
        )
        return _kernel(system, which, False)(*args), False


# -- CE mode ----------------------------------------------------------------------------------
def rollout(
    system: System,
    mean0: Tensor,
    cov0: Tensor,
    u: Tensor,
    *,
    generator: torch.Generator | None = None,
    compile: CompileMode = "auto",
    out: Tensor | None = None,
) -> Rollout:
    """Certainty-equivalence rollouts of the information state (eq. 9, Fig. 1).

    Args:
        system: the plant.
        mean0: x^p_0 (B, n).
        cov0: Σ_{0|-1} (B, n, n), symmetric positive definite.
        u: inputs (B, T, m).
        generator: unused by the deterministic CE dynamics; accepted so that callers
            can pass one uniformly (sampling of u and of (x0, Σ0) is the caller's,
            see :func:`sample_ce_inputs`).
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
    n, m = system.state_dim, system.input_dim
    checks.shape("mean0", mean0, (None, n))
    B = mean0.shape[0]
    checks.shape("cov0", cov0, (B, n, n))
    checks.shape("u", u, (B, None, m))
    checks.finite("mean0", mean0)
    checks.finite("u", u)
    checks.spd_batch("cov0", cov0)
    T = u.shape[1]
    dtype = system.dtype
    eta0 = info_state.encode(mean0.to(dtype), cov0.to(dtype))
    d = eta0.shape[-1]
    # (T, m, B) contiguous: a strided view would cost the kernel a cache miss per trajectory-step
    u_t = u.to(dtype).permute(1, 2, 0).contiguous()
    if out is None:
        out = torch.empty(T + 1, d, B, dtype=dtype)
    else:
        checks.shape("out", out, (T + 1, d, B))
        if out.dtype != dtype or not out.is_contiguous():
            raise ShapeError(f"out: expected a contiguous {dtype} tensor, got {out.dtype}")
    out[0] = eta0.T
    compiled = _use_compiled(system, B * T, compile)
    for k in range(T):
        _, compiled = _run_kernel(system, "ce", compiled, compile, out[k], u_t[k], out[k + 1])
    _raise_on_divergence(out, "CE rollout")
    # A (B, T+1, d) view of the time-major storage: a transposing copy would cost
    # more than the whole rollout; .contiguous() is the caller's when needed.
    return Rollout(eta=out.permute(2, 0, 1), u=u.to(dtype))


def _first_bad_step(out: Tensor) -> Tensor:
    """out (T+1, d, B) -> (B,) first step with a non-finite entry, -1 where none."""
    bad = ~torch.isfinite(out).all(1)  # (T+1, B)
    any_bad = bad.any(0)
    first = bad.to(torch.int8).argmax(0)
    return torch.where(any_bad, first, torch.full_like(first, -1))


def _raise_on_divergence(out: Tensor, what: str) -> None:
    # One contiguous reduction: a NaN or inf anywhere makes the sum non-finite; only then
    # pay for the elementwise scan (which also tells an overflowing sum of finite values apart).
    if bool(torch.isfinite(out.sum())):
        return
    first = _first_bad_step(out)
    idx = (first >= 0).nonzero().flatten()
    if idx.numel() == 0:
        return  # every entry is finite: only the sum overflowed
    steps = first[idx]
    raise FilterDivergenceError(
        f"{what}: the covariance lost positive definiteness (or the mean became non-finite) "
        f"in {idx.numel()} of {first.numel()} trajectories; first: trajectory "
        f"{int(idx[0])} at step {int(steps[0])}. Check the system's Jacobians and noise "
        f"covariances, or shorten the horizon if the plant is unstable.",
        trajectories=idx.tolist(),
        steps=steps.tolist(),
    )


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
    for key, val in (("n_traj", n_traj), ("horizon", horizon)):
        if not isinstance(val, int) or isinstance(val, bool) or val < 1:
            raise ConfigError(f"data.{key} must be a positive integer, got {val!r}")
    if hasattr(initial_cov, "bind"):
        initial_cov.bind(system)
    mean0 = initial_mean.sample(n_traj, system.state_dim, generator, system.dtype)
    cov0 = initial_cov.sample(n_traj, system.state_dim, generator, system.dtype)
    u = input_signal.sample(n_traj, horizon, system.input_dim, generator, system.dtype)
    return mean0, cov0, u


# -- measured mode ----------------------------------------------------------------------------
@dataclass
class Noise:
    """Pre-drawn randomness of a closed-loop run, batch last for the kernel.

    x0 (B, n) initial true states; w (T, n, B) process noise; v (T, p, B) measurement noise.
    Drawing it once and reusing it gives every policy the same noise (common random numbers).
    """

    x0: Tensor
    w: Tensor
    v: Tensor


def _gaussian(shape_batch: int, dim: int, chol: Tensor, generator, truncation, dtype):
    """(B, dim) draws of N(0, L Lᵀ), optionally rejected beyond Mahalanobis distance ``truncation``."""
    z = torch.randn(shape_batch, dim, generator=generator, dtype=dtype)
    if truncation is not None:
        # MD(Lz) = ||z||: rejection needs only the standard draws.
        for _ in range(1000):
            reject = z.norm(dim=-1) > truncation
            if not bool(reject.any()):
                break
            z[reject] = torch.randn(int(reject.sum()), dim, generator=generator, dtype=dtype)
        else:
            raise ConfigError(f"noise truncation {truncation} rejects almost every draw")
    return z @ chol.T


def sample_noise(
    system: System,
    n_traj: int,
    horizon: int,
    generator: torch.Generator,
    *,
    truncation: float | None = None,
    x0_mean: Tensor | None = None,
    x0_cov: Tensor | None = None,
) -> Noise:
    """Draw the initial true states and all process/measurement noise of a closed-loop run.

    Args:
        truncation: if set, every Gaussian draw (x0, w_k, v_k) is rejected and redrawn
            beyond this Mahalanobis distance (the paper's truncated Gaussians, §IV).
        x0_mean, x0_cov: distribution of the true x0; the system's prior by default.
            A zero covariance (e.g. ``torch.zeros``) starts every run at ``x0_mean``.
    """
    if truncation is not None and not truncation > 0:
        raise ConfigError(f"noise truncation must be > 0 (a Mahalanobis distance), got {truncation}")
    n, p, dtype = system.state_dim, system.output_dim, system.dtype
    mean = system.initial_mean if x0_mean is None else torch.as_tensor(x0_mean, dtype=dtype)
    cov = system.initial_cov if x0_cov is None else torch.as_tensor(x0_cov, dtype=dtype)
    checks.psd_matrix("x0_cov", cov)
    # A PSD factor that also allows a zero (deterministic) initial state.
    evals, evecs = torch.linalg.eigh(cov)
    cov_factor = evecs * evals.clamp_min(0).sqrt()
    x0 = mean + _gaussian(n_traj, n, cov_factor, generator, truncation, dtype)
    lw = torch.linalg.cholesky(system.process_cov)
    lv = torch.linalg.cholesky(system.measurement_cov)
    w = _gaussian(horizon * n_traj, n, lw, generator, truncation, dtype)
    v = _gaussian(horizon * n_traj, p, lv, generator, truncation, dtype)
    w = w.reshape(horizon, n_traj, n).permute(0, 2, 1).contiguous()
    v = v.reshape(horizon, n_traj, p).permute(0, 2, 1).contiguous()
    return Noise(x0=x0, w=w, v=v)


def closed_loop(
    system: System,
    policy: Policy,
    noise: Noise,
    *,
    mean0: Tensor | None = None,
    cov0: Tensor | None = None,
    compile: CompileMode = "auto",
    progress: bool = False,
) -> ClosedLoop:
    """Run the true plant and the eKF on real measurements under ``policy`` (Fig. 2).

    At step k: u_k = policy(x_{k|k-1}, Σ_{k|k-1}) (a policy with ``needs_true_state``
    also receives ``true_state=x_k``); y_k = h(x_k, u_k) + v_k; the eKF
    updates with y_k and predicts with u_k; x_{k+1} = f(x_k, u_k) + w_k.

    Args:
        policy: maps mean (B, n), cov (B, n, n) to u (B, m).
        noise: from :func:`sample_noise`; reuse it across policies for common random numbers.
        mean0, cov0: the filter's prior, (B, n) and (B, n, n); the system's by default.
    Returns:
        :class:`ClosedLoop`. Trajectories that diverge are not raised on: ``.diverged``
        holds their first bad step and their records are NaN from then on, so an
        evaluator reports them instead of folding NaN into statistics. The other
        trajectories of the batch are unaffected.
    """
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
    eta = torch.empty(T + 1, info_state.eta_dim(n), B, dtype=dtype)
    x = torch.empty(T + 1, n, B, dtype=dtype)
    mean_filt = torch.empty(T, n, B, dtype=dtype)
    u_all = torch.empty(T, m, B, dtype=dtype)
    eta[0] = info_state.encode(mean0.to(dtype), cov0.to(dtype)).T
    x[0] = noise.x0.T
    compiled = _use_compiled(system, B * T, compile)
    steps = range(T)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="closed loop", unit="step", leave=False)
    needs_x = getattr(policy, "needs_true_state", False)
    diverged = torch.full((B,), -1, dtype=torch.long)
    placeholder = _placeholder_eta(n, dtype)
    for k in steps:
        mean_k, cov_k = info_state.decode_unchecked(eta[k].T)
        u = policy(mean_k, cov_k, true_state=x[k].T) if needs_x else policy(mean_k, cov_k)
        if not isinstance(u, Tensor) or u.shape != (B, m):
            got = tuple(u.shape) if isinstance(u, Tensor) else type(u).__name__
            raise ShapeError(f"policy returned {got}, expected a tensor of shape {(B, m)}")
        u_all[k] = u.T
        (x[k + 1], eta[k + 1], mean_filt[k]), compiled = _run_kernel(
            system, "measured", compiled, compile, x[k], eta[k], u_all[k], noise.w[k], noise.v[k]
        )
        ok = (torch.isfinite(eta[k + 1]).all(0) & torch.isfinite(x[k + 1]).all(0)
              & torch.isfinite(u_all[k]).all(0))
        if not bool(ok.all()):
            newly = ~ok & (diverged < 0)
            diverged[newly] = k + 1
            # Park diverged runs on a harmless finite state so that the batch goes on;
            # their records are blanked to NaN below.
            eta[k + 1][:, ~ok] = placeholder
            x[k + 1][:, ~ok] = 0.0
    for b in (diverged >= 0).nonzero().flatten().tolist():
        s = int(diverged[b])
        eta[s:, :, b] = float("nan")
        x[s:, :, b] = float("nan")
        mean_filt[s - 1 :, :, b] = float("nan")
        u_all[s - 1 :, :, b] = float("nan")
    return ClosedLoop(
        x=x.permute(2, 0, 1), eta=eta.permute(2, 0, 1), mean_filt=mean_filt.permute(2, 0, 1),
        u=u_all.permute(2, 0, 1), diverged=diverged,
    )


def _placeholder_eta(n: int, dtype) -> Tensor:
    """η of (zero mean, identity covariance), (d, 1): where diverged runs are parked."""
    eye = torch.eye(n, dtype=dtype)
    return info_state.encode(torch.zeros(1, n, dtype=dtype), eye[None]).T


__all__ = [
    "rollout", "closed_loop", "sample_noise", "sample_ce_inputs", "Rollout", "ClosedLoop",
    "Noise", "GaussianInput", "UniformInput", "GaussianMean", "DiagUniformCov", "ScaledPriorCov",
]

if __name__ == "__main__":  # pragma: no cover - exercised through the CLI tests
    from deepksoc.cli.simulate import main

    main()
