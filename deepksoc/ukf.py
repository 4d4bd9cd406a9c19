"""Batched unscented Kalman filter in one-step-ahead predictor form: the contract of
:func:`deepksoc.ekf.step`, with sigma points in place of Jacobians.

One step maps (x_{k|k-1}, Σ_{k|k-1}) and (u_k, y_k) to (x_{k+1|k}, Σ_{k+1|k}):

    measurement update, sigma points X_i of (x_{k|k-1}, Σ_{k|k-1}):
        Y_i = h(X_i, u_k),  ŷ = Σ Wm_i Y_i
        S = Σ Wc_i (Y_i − ŷ)(Y_i − ŷ)ᵀ + Σ Wm_i Σv(X_i, u_k),   C = Σ Wc_i (X_i − x)(Y_i − ŷ)ᵀ
        K = C S⁻¹ (a solve),  x_{k|k} = x_{k|k-1} + K (y_k − ŷ),  Σ_{k|k} = Σ_{k|k-1} − K S Kᵀ
    time update, sigma points X'_i of (x_{k|k}, Σ_{k|k}):
        x_{k+1|k} = Σ Wm_i f(X'_i, u_k),  Σ_{k+1|k} = Σ Wc_i (f(X'_i) − x_{k+1|k})(…)ᵀ + Σw

With a constant Σv the last sum is Σv; a state-dependent one is averaged over the sigma points
(the transform's E[Σv(x)], exact for a Σv quadratic in x with the default set).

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

from deepksoc import _linalg, checks
from deepksoc._linalg import symmetrise
from deepksoc.errors import ConfigError
from deepksoc.systems.base import System


class Weights(NamedTuple):
    """Sigma-point weights for state size n: mean ``wm`` and covariance ``wc`` (2n+1 floats
    each, plain numbers so that compiled kernels fold them in), and the spread √(n + λ)."""

    wm: tuple[float, ...]
    wc: tuple[float, ...]
    spread: float


def weights(n: int, alpha: float, beta: float, kappa: float) -> Weights:
    """The scaled sigma-point weights (module docstring); ConfigError naming a bad parameter."""
    for name, value in (("alpha", alpha), ("beta", beta), ("kappa", kappa)):
        checks.finite_number(f"ukf: {name}", value)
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
    rest = (0.5 / (n + lam),) * (2 * n)
    return Weights((lam / (n + lam),) + rest, (wc0,) + rest, math.sqrt(n + lam))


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
    mean = torch.einsum("p,bpq->bq", values.new_tensor(w.wm), values)
    return mean, values - mean[:, None]


def _weighted_outer(wc: tuple[float, ...], a: Tensor, b: Tensor) -> Tensor:
    """Σ_p wc_p a_p b_pᵀ for a (B, P, i), b (B, P, j) -> (B, i, j)."""
    return torch.einsum("p,bpi,bpj->bij", a.new_tensor(wc), a, b)


def _noise_cov(system: System, points: Tensor, u: Tensor, w: Weights) -> Tensor:
    """Σv (B, p, p): the constant one, or Σ Wm_i Σv(X_i, u) over the sigma points."""
    if not system.state_dependent_noise:
        return system.measurement_cov.to(points)
    per_point = _through(system.measurement_cov_at, points, u)  # (B, P, p·p)
    p = system.output_dim
    return torch.einsum("p,bpq->bq", points.new_tensor(w.wm), per_point).reshape(-1, p, p)


def update(system: System, mean: Tensor, cov: Tensor, u: Tensor, y: Tensor | None,
           w: Weights, innovation: bool = False) -> tuple[Tensor, ...]:
    """The UKF's measurement update on batch-first tensors, unchecked: (x_{k|k}, Σ_{k|k}), with
    ``innovation`` also (ŷ (B, p), S (B, p, p)) (module docstring; y None: the
    certainty-equivalence update, x_{k|k} = x_{k|k-1})."""
    gain, cov_filt, y_hat, S = gain_parts(system, mean, cov, u, w)
    mean_filt = mean if y is None else mean + torch.einsum("bij,bj->bi", gain, y - y_hat)
    return (mean_filt, cov_filt, y_hat, S) if innovation else (mean_filt, cov_filt)


def gain_parts(system: System, mean: Tensor, cov: Tensor, u: Tensor,
               w: Weights) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The measurement update's parts that do not depend on y, batch first, unchecked: (the
    gain C S⁻¹ (B, n, p), Σ_{k|k} (B, n, n), ŷ (B, p), S (B, p, p))."""
    points = sigma_points(mean, cov, w.spread)
    y_pts = _through(system.h, points, u)
    y_hat, dy = _moments(y_pts, w)
    dx = points - mean[:, None]
    S = _weighted_outer(w.wc, dy, dy) + _noise_cov(system, points, u, w)
    C = _weighted_outer(w.wc, dx, dy)  # (B, n, p)
    gain = _linalg.DENSE.solve_spd(S, C.transpose(-1, -2)).transpose(-1, -2)  # C S⁻¹ (B, n, p)
    return gain, symmetrise(cov - gain @ S @ gain.transpose(-1, -2)), y_hat, S


def predict(system: System, mean_filt: Tensor, cov_filt: Tensor, u: Tensor,
            w: Weights) -> tuple[Tensor, Tensor]:
    """The UKF's time update on batch-first tensors, unchecked: (x_{k+1|k}, Σ_{k+1|k})."""
    points = sigma_points(mean_filt, cov_filt, w.spread)
    x_pts = _through(system.f, points, u)
    mean_next, dx = _moments(x_pts, w)
    return mean_next, symmetrise(_weighted_outer(w.wc, dx, dx) + system.process_cov.to(mean_filt))


def update_predict_ops(ops, system: System, mean, cov, u: Tensor, y: Tensor | None, w: Weights,
                       innovation: bool = False):
    """One unchecked UKF step on backend ``ops`` (see :mod:`deepksoc._linalg`), the form the
    rollout kernels call: ``mean`` a column and ``cov`` a matrix in the backend's form, u (B, m)
    and y (B, p) batch first. Returns (x_{k|k}, x_{k+1|k}, Σ_{k+1|k}) in the backend's form,
    with ``innovation`` also the update's ŷ (a column) and S."""
    if ops is not _linalg.SCALAR:
        mean_filt, cov_filt, *rest = update(system, ops.col_to_batch_first(mean), cov, u, y, w,
                                            innovation)
        mean_next, cov_next = predict(system, mean_filt, cov_filt, u, w)
        out = ops.col_from_batch_first(mean_filt), ops.col_from_batch_first(mean_next), cov_next
        return (*out, ops.col_from_batch_first(rest[0]), rest[1]) if innovation else out
    return _scalar_update_predict(system, mean, cov, u, y, w, innovation)


# -- the unrolled form: every sigma point a list of (B,) tensors, so that under torch.compile
# the whole step (points, f and h on them, moments, gain) fuses into one loop over the batch.

def _scalar_points(rows: list[Tensor], low: dict, spread: float) -> list[list[Tensor]]:
    n = len(rows)
    points = [rows]
    for i in range(n):
        step = {r: spread * low[(r, i)] for r in range(i, n)}
        points.append([rows[r] + step[r] if r in step else rows[r] for r in range(n)])
        points.append([rows[r] - step[r] if r in step else rows[r] for r in range(n)])
    return points


def _scalar_through(fn_rows, points: list[list[Tensor]], u: Tensor) -> list[list[Tensor]]:
    """``System.f_rows`` / ``h_rows`` of every sigma point."""
    return [list(fn_rows(p, u)) for p in points]


def _wsum(terms) -> Tensor:
    """Σ weight · value over (weight, value) pairs, without the 0 + … of builtins.sum."""
    terms = iter(terms)
    wt, v = next(terms)
    acc = wt * v
    for wt, v in terms:
        acc = acc + wt * v
    return acc


def _scalar_mean(values: list[list[Tensor]], wm: list[float]) -> list[Tensor]:
    # the default centre weight Wm_0 = 0 (λ = 0): its term is left out, not multiplied by 0
    used = [(wt, v) for wt, v in zip(wm, values) if wt != 0.0]
    return [_wsum((wt, v[j]) for wt, v in used) for j in range(len(values[0]))]


def _scalar_cross(a: list, b: list[list[Tensor]], wc: list[float]) -> list[list[Tensor]]:
    """Σ_i wc_i a_i b_iᵀ as a nested list; a_i is None where it is zero (the centre's dx)."""
    used = [(wt, ai, bi) for wt, ai, bi in zip(wc, a, b) if ai is not None and wt != 0.0]
    rows, cols = len(used[0][1]), len(used[0][2])
    return [[_wsum((wt, ai[r] * bi[c]) for wt, ai, bi in used) for c in range(cols)]
            for r in range(rows)]


def _scalar_update_predict(system: System, mean, cov, u: Tensor, y: Tensor | None, w: Weights,
                           innovation: bool = False):
    mean_filt, cov_filt, *rest = scalar_update(system, mean, cov, u, y, w, innovation)
    return (mean_filt, *scalar_predict(system, mean_filt, cov_filt, u, w), *rest)


def scalar_update(system: System, mean, cov, u: Tensor, y: Tensor | None, w: Weights,
                  innovation: bool = False):
    """The measurement update in the unrolled form (``mean`` a column, ``cov`` a nested list of
    (B,) tensors; u, y batch first): (x_{k|k}, Σ_{k|k}), with ``innovation`` also (ŷ, S)."""
    ops = _linalg.SCALAR
    wm, wc = w.wm, w.wc
    rows = [r[0] for r in mean]
    n, p = len(rows), system.output_dim
    points = _scalar_points(rows, ops.cholesky(cov), w.spread)
    if system.state_dependent_noise:
        # the points stacked into one (B, P, n) batch: Σv has no coordinate-wise form
        stacked = torch.stack([torch.stack(pt, -1) for pt in points], 1)
        R = ops.from_batch_first(_noise_cov(system, stacked, u, w))
    else:
        R = system.measurement_cov.to(u)
    y_pts = _scalar_through(system.h_rows, points, u)
    y_hat = _scalar_mean(y_pts, wm)
    dy = [[v[j] - y_hat[j] for j in range(p)] for v in y_pts]
    dx = [None] + [[v[j] - rows[j] for j in range(n)] for v in points[1:]]
    S = _scalar_cross(dy, dy, wc)
    S = [[S[i][j] + R[i][j] for j in range(p)] for i in range(p)]
    C = _scalar_cross(dx, dy, wc)  # (n, p)
    gain_t = ops.solve_spd(S, ops.t(C))  # (C S⁻¹)ᵀ = S⁻¹ Cᵀ (p, n)
    # Σ_{k|k} = Σ − K S Kᵀ = Σ − K Cᵀ (K S = C)
    kc = ops.mm(ops.t(gain_t), ops.t(C))
    cov_filt = ops.symmetrise([[cov[i][j] - kc[i][j] for j in range(n)] for i in range(n)])
    if y is None:
        mean_filt = mean
    else:
        innov = [y[:, j] - y_hat[j] for j in range(p)]
        mean_filt = _linalg.Column([[rows[i] + sum(gain_t[j][i] * innov[j] for j in range(p))]
                                    for i in range(n)])
    return (mean_filt, cov_filt, _linalg.Column([[r] for r in y_hat]), S) if innovation else \
        (mean_filt, cov_filt)


def scalar_predict(system: System, mean_filt, cov_filt, u: Tensor, w: Weights):
    """The time update in the unrolled form: (x_{k+1|k} a column, Σ_{k+1|k})."""
    ops = _linalg.SCALAR
    rows = [r[0] for r in mean_filt]
    n = len(rows)
    W = system.process_cov.to(u)
    points = _scalar_points(rows, ops.cholesky(cov_filt), w.spread)
    x_pts = _scalar_through(system.f_rows, points, u)
    mean_next = _scalar_mean(x_pts, w.wm)
    dxn = [[v[j] - mean_next[j] for j in range(n)] for v in x_pts]
    P = _scalar_cross(dxn, dxn, w.wc)
    cov_next = ops.symmetrise([[P[i][j] + W[i, j] for j in range(n)] for i in range(n)])
    return _linalg.Column([[r] for r in mean_next]), cov_next


def innovation(system: System, mean: Tensor, cov: Tensor, u: Tensor, w: Weights) -> tuple[Tensor, Tensor]:
    """The UKF's predicted measurement ŷ (B, p) and innovation covariance S (B, p, p) at
    (x_{k|k-1}, Σ_{k|k-1}). Unchecked (metrics)."""
    points = sigma_points(mean, cov, w.spread)
    y_hat, dy = _moments(_through(system.h, points, u), w)
    return y_hat, _weighted_outer(w.wc, dy, dy) + _noise_cov(system, points, u, w)
