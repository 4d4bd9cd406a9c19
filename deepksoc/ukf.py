"""Batched unscented Kalman filter in one-step-ahead predictor form: the contract of
:func:`deepksoc.ekf.step`, with sigma points in place of Jacobians.

One step maps (x_{k|k-1}, Σ_{k|k-1}) and (u_k, y_k) to (x_{k+1|k}, Σ_{k+1|k}):

    measurement update, sigma points X_i of (x_{k|k-1}, Σ_{k|k-1}):
        Y_i = h(X_i, u_k),  ŷ = Σ Wm_i Y_i
        S = Σ Wc_i (Y_i − ŷ)(Y_i − ŷ)ᵀ + Σv,   C = Σ Wc_i (X_i − x)(Y_i − ŷ)ᵀ
        K = C S⁻¹ (a solve),  x_{k|k} = x_{k|k-1} + K (y_k − ŷ),  Σ_{k|k} = Σ_{k|k-1} − K S Kᵀ
    time update, sigma points X'_i of (x_{k|k}, Σ_{k|k}):
        x_{k+1|k} = Σ Wm_i f(X'_i, u_k),  Σ_{k+1|k} = Σ Wc_i (f(X'_i) − x_{k+1|k})(…)ᵀ + Σw

``y=None`` is the certainty-equivalence step: y is taken as the predicted measurement mean ŷ,
so the innovation is zero and x_{k|k} = x_{k|k-1}, while the covariance still updates.

**Sigma points.** The scaled symmetric set of 2n + 1 points (Julier 2002; Wan & van der Merwe
2000): X_0 = x, X_{±i} = x ± √(n + λ) L e_i with Σ = L Lᵀ and λ = α²(n + κ) − n; weights
Wm_0 = λ / (n + λ), Wc_0 = Wm_0 + 1 − α² + β, Wm_i = Wc_i = 1 / (2(n + λ)). The defaults
α = 1, β = 2, κ = 0 give λ = 0: the points sit at ±√n standard deviations along the Cholesky
columns, the centre carries no weight in the mean (Wm_0 = 0) and Wc_0 = 2, which for a Gaussian
prior matches the fourth moment (β = 2 makes the transform exact for the variance of a scalar
quadratic). The mean stays an affine combination for any α, κ (the weights sum to 1). A
negative *covariance* centre weight Wc_0 (small α with small β) would make Σ an indefinite
combination, so such parameters are refused by name, as is n + λ ≤ 0.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from deepksoc import ekf
from deepksoc._linalg import symmetrise
from deepksoc.errors import ConfigError
from deepksoc.systems.base import System


class Weights(NamedTuple):
    """Sigma-point weights for state size n: mean ``wm`` (2n+1,), covariance ``wc`` (2n+1,),
    and the spread √(n + λ)."""

    wm: Tensor
    wc: Tensor
    spread: float


def weights(n: int, alpha: float, beta: float, kappa: float, dtype=torch.float64) -> Weights:
    """The scaled sigma-point weights (module docstring); ConfigError naming a bad parameter."""
    for name, value in (("alpha", alpha), ("beta", beta), ("kappa", kappa)):
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise ConfigError(f"ukf: {name} must be a finite number, got {value!r}")
    if not alpha > 0:
        raise ConfigError(f"ukf: alpha must be > 0 (the spread of the sigma points), got {alpha}")
    lam = alpha**2 * (n + kappa) - n
    if not n + lam > 0:
        raise ConfigError(f"ukf: alpha={alpha}, kappa={kappa} give n + λ = {n + lam:.3g} <= 0 "
                          f"for n = {n}: no sigma points; use kappa > {-n}")
    wc0 = lam / (n + lam) + 1 - alpha**2 + beta
    if wc0 < 0:
        floor = alpha**2 - 1 - lam / (n + lam)
        raise ConfigError(f"ukf: alpha={alpha}, beta={beta}, kappa={kappa} give the centre "
                          f"covariance weight Wc_0 = {wc0:.3g} < 0 for n = {n}, which can make "
                          f"the covariance indefinite; raise beta (to >= {floor:.3g}) or alpha")
    rest = torch.full((2 * n,), 0.5 / (n + lam), dtype=dtype)
    wm = torch.cat([torch.tensor([lam / (n + lam)], dtype=dtype), rest])
    wc = torch.cat([torch.tensor([wc0], dtype=dtype), rest])
    return Weights(wm, wc, math.sqrt(n + lam))


def sigma_points(mean: Tensor, cov: Tensor, spread: float) -> Tensor:
    """mean (B, n), cov (B, n, n) -> points (B, 2n+1, n): x, x + spread·L e_i, x − spread·L e_i.

    A covariance that is not positive definite gives NaN points (reported as divergence).
    """
    low, info = torch.linalg.cholesky_ex(cov)
    low = torch.where((info != 0)[:, None, None], torch.full_like(low, float("nan")), low)
    cols = spread * low.transpose(-1, -2)  # (B, n, n): row i is spread · L e_i
    return torch.cat([mean[:, None], mean[:, None] + cols, mean[:, None] - cols], 1)


def _through(fn, points: Tensor, u: Tensor) -> Tensor:
    """fn applied to every sigma point of every trajectory: (B, P, n) -> (B, P, q)."""
    B, P, n = points.shape
    out = fn(points.reshape(B * P, n), u.repeat_interleave(P, 0))
    return out.reshape(B, P, -1)


def _moments(values: Tensor, w: Weights) -> tuple[Tensor, Tensor]:
    """Weighted mean (B, q) and the centred values (B, P, q)."""
    mean = torch.einsum("p,bpq->bq", w.wm, values)
    return mean, values - mean[:, None]


def update_predict(system: System, mean: Tensor, cov: Tensor, u: Tensor, y: Tensor | None,
                   w: Weights) -> ekf.StepOutput:
    """One unchecked UKF step on batch-first tensors (module docstring)."""
    R = system.measurement_cov.to(mean)
    W = system.process_cov.to(mean)
    points = sigma_points(mean, cov, w.spread)
    y_pts = _through(system.h, points, u)
    y_hat, dy = _moments(y_pts, w)
    dx = points - mean[:, None]
    S = torch.einsum("p,bpi,bpj->bij", w.wc, dy, dy) + R
    C = torch.einsum("p,bpi,bpj->bij", w.wc, dx, dy)  # (B, n, p)
    low, info = torch.linalg.cholesky_ex(S)
    gain = torch.cholesky_solve(C.transpose(-1, -2), low).transpose(-1, -2)  # C S⁻¹ (B, n, p)
    gain = torch.where((info != 0)[:, None, None], torch.full_like(gain, float("nan")), gain)
    mean_filt = mean if y is None else mean + torch.einsum("bij,bj->bi", gain, y - y_hat)
    cov_filt = symmetrise(cov - gain @ S @ gain.transpose(-1, -2))
    points = sigma_points(mean_filt, cov_filt, w.spread)
    x_pts = _through(system.f, points, u)
    mean_next, dx = _moments(x_pts, w)
    cov_next = symmetrise(torch.einsum("p,bpi,bpj->bij", w.wc, dx, dx) + W)
    return ekf.StepOutput(mean_filt, mean_next, cov_next)


def step(system: System, mean: Tensor, cov: Tensor, u: Tensor, y: Tensor | None = None, *,
         alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0) -> tuple[Tensor, Tensor]:
    """One checked UKF step for a batch of filters; the contract of :func:`deepksoc.ekf.step`.

    Args:
        system: the plant.
        mean: x_{k|k-1} (B, n).
        cov: Σ_{k|k-1} (B, n, n), symmetric positive definite.
        u: u_k (B, m).
        y: y_k (B, p), or None for the certainty-equivalence step (innovation zero).
        alpha, beta, kappa: the sigma-point parameters (module docstring).
    Returns:
        (x_{k+1|k} (B, n), Σ_{k+1|k} (B, n, n)).
    Raises:
        ShapeError, NonFiniteError, CovarianceError on bad input; ConfigError on bad
        parameters; FilterDivergenceError naming the trajectories whose Σ_{k+1|k} is not
        positive definite or whose mean is not finite.
    """
    ekf.check_step_inputs(system, mean, cov, u, y)
    w = weights(system.state_dim, alpha, beta, kappa, mean.dtype)
    out = update_predict(system, mean, cov, u, y, w)
    ekf.raise_if_diverged(out.mean_next, out.cov_next, step_index=None, filter_name="UKF")
    return out.mean_next, out.cov_next
