"""The information state η = M(x, Σ) = [x, vech(L)], Σ = L Lᵀ (§III-D, eq. 15).

vech stacks the lower triangle of the Cholesky factor column by column. With
the cost weight Q** = blkdiag(Q, Q_1, ..., Q_n), Q_j = Q[j:, j:] (0-based),
ηᵀ Q** η = xᵀ Q x + tr(Q Σ) exactly (Proposition 3), so the wide-sense cost
(eq. 10) is a quadratic form in η.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from deepksoc import _linalg, checks
from deepksoc.errors import CovarianceError, ShapeError


def eta_dim(n: int) -> int:
    """Dimension of η for an n-dimensional state: n + n(n+1)/2."""
    return n + n * (n + 1) // 2


def state_dim_of(d: int) -> int:
    """Invert :func:`eta_dim`; refuse a d that is no η dimension."""
    # d = n + n(n+1)/2  <=>  n^2 + 3n - 2d = 0
    n = int(round((-3 + math.sqrt(9 + 8 * d)) / 2))
    if n < 1 or eta_dim(n) != d:
        raise ShapeError(f"eta: last dimension {d} is not n + n(n+1)/2 for any state size n")
    return n


def encode(mean: Tensor, cov: Tensor) -> Tensor:
    """η = [x, vech(chol Σ)].

    Args:
        mean: (..., n).
        cov: (..., n, n), symmetric positive definite.
    Returns:
        η: (..., n + n(n+1)/2).
    Raises:
        CovarianceError naming the first batch index whose Σ is not positive definite.
    """
    n = mean.shape[-1]
    if cov.shape[-2:] != (n, n) or cov.shape[:-2] != mean.shape[:-1]:
        raise ShapeError(
            f"encode: mean {tuple(mean.shape)} and cov {tuple(cov.shape)} do not match "
            f"(expected cov of shape {tuple(mean.shape[:-1]) + (n, n)})"
        )
    checks.finite("encode: mean", mean)
    checks.finite("encode: cov", cov)
    eta = encode_unchecked(mean, cov)
    bad = ~torch.isfinite(eta[..., n:]).all(-1)
    if bool(bad.any()):
        index = tuple(bad.nonzero()[0].tolist())
        raise CovarianceError(
            f"encode: cov{list(index)} is not positive definite "
            f"({int(bad.sum())} of {bad.numel()} matrices fail)"
        )
    return eta


def encode_unchecked(mean: Tensor, cov: Tensor) -> Tensor:
    """:func:`encode` without its checks: NaN factor entries where Σ is not positive definite.

    A ``cov`` broadcast along leading dimensions (an ``expand``: stride 0, as a lookahead's
    branches share their covariance) is factored once per distinct matrix, not per copy."""
    factor = distinct_factor(cov)
    return torch.cat([mean, factor.expand(*mean.shape[:-1], factor.shape[-1])], dim=-1)


def distinct_factor(cov: Tensor) -> Tensor:
    """vech(chol Σ) of ``cov`` (..., n, n) (NaN entries where Σ is not positive definite), each
    leading dimension it is broadcast along (stride 0) of size 1: one factor per distinct
    matrix, broadcastable to the others."""
    return _linalg.cholesky_vech(_linalg.symmetrise(_distinct(cov)))


def _distinct(cov: Tensor) -> Tensor:
    """``cov`` (..., n, n) with each leading dimension it is broadcast along (stride 0) cut to
    size 1: the distinct matrices, broadcastable back."""
    keep = tuple(slice(0, 1) if size > 1 and stride == 0 else slice(None)
                 for size, stride in zip(cov.shape[:-2], cov.stride()[:-2], strict=True))
    return cov[keep]


def decode(eta: Tensor) -> tuple[Tensor, Tensor]:
    """M⁻¹: η -> (x, Σ = L Lᵀ). eta (..., d) -> mean (..., n), cov (..., n, n)."""
    state_dim_of(eta.shape[-1])
    checks.finite("decode: eta", eta)
    return decode_unchecked(eta)


def decode_unchecked(eta: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`decode` without the finiteness check, for hot loops that check elsewhere."""
    n = state_dim_of(eta.shape[-1])
    lower = _linalg.unvech(eta[..., n:], n)
    return eta[..., :n], lower @ lower.transpose(-1, -2)


def cost_weight(Q: Tensor, uncertainty_weight: float = 1.0) -> Tensor:
    """Q** = blkdiag(Q, w·Q_1, ..., w·Q_n), Q_j = Q[j:, j:], so ηᵀQ**η = xᵀQx + w·tr(QΣ).

    Args:
        Q: (n, n) symmetric positive semi-definite state weight.
        uncertainty_weight: w ≥ 0 scaling the tr(QΣ) block (1 is the paper's cost).
    Returns:
        (d, d) with d = n + n(n+1)/2.
    """
    Q = torch.as_tensor(Q, dtype=torch.float64) if not isinstance(Q, Tensor) else Q
    checks.psd_matrix("Q", Q)
    if not (uncertainty_weight >= 0 and math.isfinite(uncertainty_weight)):
        raise CovarianceError(f"uncertainty_weight must be finite and >= 0, got {uncertainty_weight}")
    n = Q.shape[0]
    blocks = [Q] + [uncertainty_weight * Q[j:, j:] for j in range(n)]
    return torch.block_diag(*blocks)
