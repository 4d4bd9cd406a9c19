"""The randomness of a closed-loop run, drawn once so that every policy sees the same (common
random numbers).

An evaluation's seed s draws its true x0 and all of its noise from its own streams
(:func:`seed_noise`, :mod:`deepksoc.streams`), so a seed's numbers do not depend on how many
seeds run beside it; a dataset's or a training batch's noise comes from the one
``torch.Generator`` of its recipe (:func:`sample_noise`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from deepksoc import checks, streams
from deepksoc.errors import ConfigError
from deepksoc.options import InitialState
from deepksoc.systems.base import System


@dataclass
class Noise:
    """Pre-drawn randomness of a closed-loop run, batch last for the kernel.

    x0 (B, n) initial true states; w (T, n, B) process noise; v (T, p, B) measurement noise,
    or, where ``v_standard`` (a system with state-dependent Σv), its standard normal draws z,
    which the plant scales to v = chol(Σv(x_k, u_k)) z at each step.
    """

    x0: Tensor
    w: Tensor
    v: Tensor
    v_standard: bool = False
    # the seeds :func:`seed_noise` drew each trajectory from (None for one generator's draws):
    # randomness a closed loop adds (the particle filter's) is drawn per seed from them
    seeds: tuple[int, ...] | None = None


def _gaussian(n_draws: int, dim: int, chol: Tensor, generator, truncation, dtype):
    """(n_draws, dim) draws of N(0, L Lᵀ), optionally rejected beyond Mahalanobis ``truncation``."""
    z = torch.randn(n_draws, dim, generator=generator, dtype=dtype)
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
    law = _NoiseLaw(system, truncation, x0_mean, x0_cov)
    x0, w, v = law.draw(n_traj, horizon, generator)
    return Noise(x0=x0, w=w.permute(0, 2, 1).contiguous(), v=v.permute(0, 2, 1).contiguous(),
                 v_standard=law.standard)


class _NoiseLaw:
    """The factors of a run's three Gaussians (x0, w, v), checked and factorised once for any
    number of draws."""

    def __init__(self, system: System, truncation: float | None, x0_mean: Tensor | None,
                 x0_cov: Tensor | None):
        if truncation is not None and not truncation > 0:
            raise ConfigError(f"noise truncation must be > 0 (a Mahalanobis distance), got {truncation}")
        n, p, dtype = system.state_dim, system.output_dim, system.dtype
        self.n, self.p, self.dtype, self.truncation = n, p, dtype, truncation
        self.mean = system.initial_mean if x0_mean is None else torch.as_tensor(x0_mean, dtype=dtype)
        cov = system.initial_cov if x0_cov is None else torch.as_tensor(x0_cov, dtype=dtype)
        checks.psd_matrix("x0_cov", cov)
        # A PSD factor that also allows a zero (deterministic) initial state.
        evals, evecs = torch.linalg.eigh(cov)
        self.x0_factor = evecs * evals.clamp_min(0).sqrt()
        self.lw = torch.linalg.cholesky(system.process_cov)
        self.standard = system.state_dependent_noise
        # truncation acts on the standard draws (MD(Lz) = ‖z‖), so it means the same either way
        self.lv = (torch.eye(p, dtype=dtype) if self.standard
                   else torch.linalg.cholesky(system.measurement_cov))

    def draw(self, n_traj: int, horizon: int, generator: torch.Generator):
        """x0 (n_traj, n), w (horizon, n_traj, n), v (horizon, n_traj, p), in this order from
        ``generator``."""
        n, p, dtype, trunc = self.n, self.p, self.dtype, self.truncation
        x0 = self.mean + _gaussian(n_traj, n, self.x0_factor, generator, trunc, dtype)
        w = _gaussian(horizon * n_traj, n, self.lw, generator, trunc, dtype)
        v = _gaussian(horizon * n_traj, p, self.lv, generator, trunc, dtype)
        return x0, w.view(horizon, n_traj, n), v.view(horizon, n_traj, p)


def scale_measurement_noise(system: System, x: Tensor, u: Tensor, z: Tensor) -> Tensor:
    """v = chol(Σv(x, u)) z for batch-first x (B, n), u (B, m), z (B, p): the plant's noise of
    a system with state-dependent Σv."""
    low = torch.linalg.cholesky(system.measurement_cov_at(x, u))
    return (low @ z.unsqueeze(-1)).squeeze(-1)


def zero_start(system: System) -> dict:
    """The ``sample_noise`` arguments of a true x0 at the origin; ConfigError where the input
    moves nothing there (the unknown-gain plant's origin has gain b = 0): such a run would
    measure only noise, whatever the policy."""
    n, m, dtype = system.state_dim, system.input_dim, system.dtype
    zero = torch.zeros(1, n, dtype=dtype)
    if not bool(system.jac_f_u(zero, torch.zeros(1, m, dtype=dtype)).abs().gt(0).any()):
        raise ConfigError(f"x0=zero: the input of system '{system.name}' has no effect at the "
                          f"origin (∂f/∂u = 0 there), so no policy could act; start from the "
                          f"prior instead (eval.x0=prior / search.x0=prior)")
    return dict(x0_mean=torch.zeros(n, dtype=dtype), x0_cov=torch.zeros(n, n, dtype=dtype))


def seed_noise(system: System, seeds, horizon: int, *, truncation: float | None,
               x0: InitialState | str, key: str = "eval.x0",
               draws: int = streams.DRAWS) -> Noise:
    """The noise of each seed from its own counter-based stream (:mod:`deepksoc.streams`,
    draws version ``draws``, :data:`~deepksoc.streams.DRAWS` unless an older file is remade),
    stacked on the batch: the true x0's standard draws, then (w_k, v_k) step by step, so that
    a seed's step k depends on neither the other seeds, the horizon nor the thread count.
    ``x0`` (its setting ``key``) says where the true state starts."""
    x0 = checks.option(InitialState, key, x0)
    kwargs = zero_start(system) if x0 is InitialState.zero else {}
    law = _NoiseLaw(system, truncation, kwargs.get("x0_mean"), kwargs.get("x0_cov"))
    seeds = tuple(seeds)
    n, p, dtype = system.state_dim, system.output_dim, system.dtype
    # row 0: x0's n draws (its last p unused); row k + 1: step k's (w_k, v_k); (T + 1, n + p, B),
    # the kernel's layout
    z = streams.plant_normals(seeds, horizon + 1, (n, p), truncation=law.truncation,
                              draws=draws).to(dtype)
    x0 = law.mean + z[0, :n].T @ law.x0_factor.T
    steps = z[1:]
    w = torch.matmul(law.lw, steps[:, :n])
    v = steps[:, n:].contiguous() if law.standard else torch.matmul(law.lv, steps[:, n:])
    return Noise(x0=x0, w=w, v=v, v_standard=law.standard, seeds=tuple(map(int, seeds)))
