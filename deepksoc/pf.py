"""A bootstrap particle filter: the posterior yardstick beside the policy's filter.

Given a closed loop's inputs u_k and measurements y_k, M particles per seed approximate the
predictive posterior p(x_k | y_0 … y_{k−1}), the density whose mean and covariance the eKF's
and UKF's (x_{k|k−1}, Σ_{k|k−1}) approximate. Per step: the particles' mean and covariance are
recorded; each particle is weighted by N(y_k; h(X, u_k), Σv(X, u_k)); systematic resampling (one
uniform per seed and step) draws M equally weighted particles; each is moved by
f(X, u_k) + w, w ~ N(0, Σw). All seeds × particles step as one batch.

The model is the Gaussian one of :class:`~deepksoc.systems.base.System`; closed loops drawn
with ``eval.truncation`` have truncated noise the particle filter does not know of (a small
bias at the usual bounds). With M particles the Monte Carlo error of the mean is O(1/√M).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from deepksoc import checks
from deepksoc.errors import ConfigError
from deepksoc.systems.base import System

# The particle filter's draws are a stream of their own: seeding it like the plant noise
# (``manual_seed(seed)``) would reuse the very numbers the closed loop drew.
STREAM = 0x5EED_0F_9F
# ... and the particle filter that feeds a closed loop's policy (filter=pf) a third, so that the
# yardstick beside it is an independent run.
LOOP_STREAM = 0x5EED_1F_9F
# Process-noise draws are made this many steps at a time per seed (memory ~ B·M·n·8 bytes each).
_BLOCK_BYTES = 64 * 2**20


def systematic_resample(weights: Tensor, offsets: Tensor) -> Tensor:
    """Indices (B, M) of systematic resampling: weights (B, M) normalised, offsets (B,) in [0, 1).

    Particle j is kept as many times as the grid (i + offset)/M falls into its slice of the
    cumulative weights: every particle with weight ≥ 1/M survives; the variance is the lowest
    of the common schemes (Douc, Cappé & Moulines 2005).
    """
    B, M = weights.shape
    cum = torch.cumsum(weights, -1)
    cum[:, -1] = 1.0  # rounding must not leave the last grid point beyond the end
    grid = (torch.arange(M, dtype=weights.dtype) + offsets[:, None]) / M
    return torch.searchsorted(cum, grid).clamp_max(M - 1)


class ParticleFilter:
    """The bootstrap filter of the module docstring, stepped one measurement at a time: the
    belief that :class:`deepksoc.filters.PF` carries through a closed loop (``filter=pf``) and
    that the yardstick (:func:`bootstrap`) runs beside the policy's filter.

    Args:
        particles: M per seed (an integer >= 2; ``key`` names the setting in errors).
        seeds: B integers: seed s draws from ``numpy.random.default_rng(s ^ stream)`` (numpy's
            ziggurat normals: the particles' noise is most of the particle filter's time, and
            torch's generator is several times slower), so a seed's numbers do not depend on
            the other seeds.
        horizon: the number of steps it will be stepped (its draws come in blocks).
        mean0, cov0: the prior of x_0, (B, n) and (B, n, n).
    """

    def __init__(self, system: System, *, particles: int, seeds, horizon: int, mean0: Tensor,
                 cov0: Tensor, stream: int = STREAM, key: str = "eval.particles"):
        checks.integer(key, particles, minimum=2)
        self.system, self.M, self.horizon = system, particles, horizon
        seeds = [int(s) for s in seeds]
        B, n = len(seeds), system.state_dim
        checks.shape("mean0", mean0, (B, n))
        checks.shape("cov0", cov0, (B, n, n))
        self._gens = [np.random.default_rng(s ^ stream) for s in seeds]
        self._lw, self._lv = (torch.linalg.cholesky(c)
                              for c in (system.process_cov, system.measurement_cov))
        z0 = self._draw((particles, n))
        self.X = mean0[:, None] + z0 @ torch.linalg.cholesky(cov0).transpose(-1, -2)  # (B, M, n)
        self._block = max(1, _BLOCK_BYTES // (B * particles * n * 8))
        self.k = 0

    def _draw(self, shape, uniform=False) -> Tensor:
        per_seed = [g.random(shape) if uniform else g.standard_normal(shape) for g in self._gens]
        return torch.from_numpy(np.stack(per_seed)).to(self.system.dtype)

    def moments(self) -> tuple[Tensor, Tensor]:
        """The particles' mean (B, n) and covariance (B, n, n): those of p(x_k | y_0 … y_{k−1})."""
        mu = self.X.mean(1)
        d = self.X - mu[:, None]
        return mu, d.transpose(-1, -2) @ d / (self.M - 1)

    def _predicted_measurements(self, u: Tensor) -> tuple[Tensor, Tensor]:
        """u repeated per particle (B·M, m) and h of every particle (B, M, p)."""
        system, X, M = self.system, self.X, self.M
        B, _, n = X.shape
        u_rep = u[:, None].expand(B, M, system.input_dim).reshape(B * M, system.input_dim)
        return u_rep, system.h(X.reshape(B * M, n), u_rep).reshape(B, M, system.output_dim)

    def innovation(self, u: Tensor) -> tuple[Tensor, Tensor]:
        """The predicted measurement's mean ŷ (B, p) and covariance S (B, p, p) under the
        particles (with the mean Σv), for the innovation metrics."""
        u_rep, pred = self._predicted_measurements(torch.nan_to_num(u))
        y_hat = pred.mean(1)
        dy = pred - y_hat[:, None]
        return y_hat, dy.transpose(-1, -2) @ dy / (self.M - 1) + _mean_noise_cov(
            self.system, self.X, u_rep)

    def update(self, u: Tensor, y: Tensor) -> Tensor:
        """Weigh by y_k (B, p) under u_k (B, m) and resample systematically; seeds whose u or y
        is not finite are left unweighted. Returns x_{k|k} (B, n), the weighted mean."""
        X, M = self.X, self.M
        B, _, n = X.shape
        if self.k % self._block == 0:
            todo = max(1, min(self._block, self.horizon - self.k))
            self._w_draws = self._draw((todo, M, n))
            self._offsets = self._draw((todo,), uniform=True)
        ok = torch.isfinite(u).all(-1) & torch.isfinite(y).all(-1)
        u, y = torch.nan_to_num(u), torch.nan_to_num(y)
        u_rep, pred = self._predicted_measurements(u)
        logw = _log_likelihood(self.system, self._lv, X, u_rep, y[:, None] - pred)
        logw = torch.where(ok[:, None], logw, torch.zeros_like(logw))
        weights = torch.softmax(logw, -1)
        mean_filt = (weights[..., None] * X).sum(1)
        idx = systematic_resample(weights, self._offsets[:, self.k % self._block])
        self.X = torch.gather(X, 1, idx[..., None].expand(B, M, n))
        return mean_filt

    def predict(self, u: Tensor) -> None:
        """Move every particle with u_k (B, m): f(X, u_k) + w, w ~ N(0, Σw)."""
        system, X, M = self.system, self.X, self.M
        B, _, n = X.shape
        u_rep = torch.nan_to_num(u)[:, None].expand(B, M, system.input_dim).reshape(
            B * M, system.input_dim)
        self.X = (system.f(X.reshape(B * M, n), u_rep).reshape(B, M, n)
                  + self._w_draws[:, self.k % self._block] @ self._lw.T)
        self.k += 1


def bootstrap(system: System, u: Tensor, y: Tensor, *, particles: int, seeds,
              mean0: Tensor | None = None, cov0: Tensor | None = None,
              progress: bool = False) -> tuple[Tensor, Tensor]:
    """The particle filter's predictive moments along recorded inputs and measurements.

    Args:
        u: inputs (B, N, m); y: measurements (B, N, p). Steps where a seed's y or u is not
            finite (a diverged closed loop) leave its particles unweighted.
        particles: M per seed.
        seeds: B integers, as for :class:`ParticleFilter`.
        mean0, cov0: the prior of x_0, (B, n) and (B, n, n); the system's by default.
    Returns:
        mean (B, N, n) and cov (B, N, n, n) of p(x_k | y_0 … y_{k−1}), k = 0 … N−1.
    """
    n, m, p, dtype = system.state_dim, system.input_dim, system.output_dim, system.dtype
    checks.shape("u", u, (None, None, m))
    B, N = u.shape[:2]
    checks.shape("y", y, (B, N, p))
    seeds = [int(s) for s in seeds]
    if len(seeds) != B:
        raise ConfigError(f"pf: {len(seeds)} seeds for {B} trajectories")
    filt = ParticleFilter(
        system, particles=particles, seeds=seeds, horizon=N,
        mean0=system.initial_mean.expand(B, n) if mean0 is None else mean0,
        cov0=system.initial_cov.expand(B, n, n) if cov0 is None else cov0)
    means = torch.empty(B, N, n, dtype=dtype)
    covs = torch.empty(B, N, n, n, dtype=dtype)
    steps = range(N)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="particle filter", unit="step", leave=False)
    for k in steps:
        means[:, k], covs[:, k] = filt.moments()
        filt.update(u[:, k], y[:, k])
        filt.predict(u[:, k])
    return means, covs


def _mean_noise_cov(system: System, X: Tensor, u_rep: Tensor) -> Tensor:
    """Σv averaged over the particles (B, p, p): the constant Σv unless it depends on x."""
    B, M, n = X.shape
    if not system.state_dependent_noise:
        return system.measurement_cov.expand(B, -1, -1)
    return system.measurement_cov_at(X.reshape(B * M, n), u_rep).reshape(B, M, *(
        system.measurement_cov.shape)).mean(1)


def _log_likelihood(system: System, lv: Tensor, X: Tensor, u_rep: Tensor, resid: Tensor) -> Tensor:
    """log N(resid; 0, Σv) per particle up to a constant: resid (B, M, p) -> (B, M)."""
    B, M, p = resid.shape
    if not system.state_dependent_noise:  # one factor for all; its log-determinant cancels
        r = torch.linalg.solve_triangular(lv, resid.reshape(-1, p).T, upper=False).T
        return -0.5 * (r * r).sum(-1).reshape(B, M)
    low = torch.linalg.cholesky(system.measurement_cov_at(X.reshape(B * M, -1), u_rep))
    r = torch.linalg.solve_triangular(low, resid.reshape(-1, p, 1), upper=False).squeeze(-1)
    log_det = torch.log(torch.diagonal(low, dim1=-2, dim2=-1)).sum(-1)
    return (-0.5 * (r * r).sum(-1) - log_det).reshape(B, M)
