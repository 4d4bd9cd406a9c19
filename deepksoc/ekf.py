"""Batched extended Kalman filter in one-step-ahead predictor form (§III-B, eqs. 6-7).

One step maps (x_{k|k-1}, Σ_{k|k-1}) and (u_k, y_k) to (x_{k+1|k}, Σ_{k+1|k}):

    measurement update, linearised at x_{k|k-1}:
        H_k = ∂h/∂x (x_{k|k-1}, u_k),   S_k = H_k Σ_{k|k-1} H_kᵀ + Σv(x_{k|k-1}, u_k)
        Ω_k = Σ_{k|k-1} H_kᵀ S_k⁻¹                          (a solve, not an inverse)
        x_{k|k} = x_{k|k-1} + Ω_k (y_k − h(x_{k|k-1}, u_k))
        Σ_{k|k} = (I − Ω_k H_k) Σ_{k|k-1} (I − Ω_k H_k)ᵀ + Ω_k Σv Ω_kᵀ   (Joseph form)
    time update, linearised at x_{k|k}:
        F_k = ∂f/∂x (x_{k|k}, u_k)
        x_{k+1|k} = f(x_{k|k}, u_k),   Σ_{k+1|k} = F_k Σ_{k|k} F_kᵀ + Σw

``y=None`` is the certainty-equivalence step (eq. 9): the innovation is zero, so
x_{k|k} = x_{k|k-1} and the information state evolves deterministically.

The Joseph form keeps Σ symmetric positive semi-definite under rounding, where
the short form (I − ΩH)Σ can lose definiteness (and where, with Σ ≫ Σv, its
expansion Σ − ΩHΣ − (ΩHΣ)ᵀ + ΩSΩᵀ cancels to rounding noise). Both covariances
are exactly symmetric: each is a product known to be symmetric (plus a covariance),
of which the unrolled backend computes the lower triangle only and the dense one
symmetrises the whole.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from deepksoc import _linalg, checks
from deepksoc.errors import FilterDivergenceError
from deepksoc.systems.base import System


class StepOutput(NamedTuple):
    mean_filt: Tensor  # x_{k|k} (B, n)
    mean_next: Tensor  # x_{k+1|k} (B, n)
    cov_next: Tensor  # Σ_{k+1|k} (B, n, n)


def update_ops(ops, system: System, mean, cov, u: Tensor, y: Tensor | None):
    """The measurement update on backend ``ops`` (see :mod:`deepksoc._linalg`), unchecked:
    (x_{k|k-1}, Σ_{k|k-1}) and y_k -> (x_{k|k}, Σ_{k|k}), linearised at x_{k|k-1}.

    ``mean`` is a column matrix and ``cov`` a matrix in the backend's form; u (B, m) and y
    (B, p) are batch-first tensors (y None: the certainty-equivalence update, x_{k|k} =
    x_{k|k-1}). Pure tensor code: safe to ``torch.compile``.
    """
    x_pred = ops.col_to_batch_first(mean)
    R = ops.from_batch_first(system.measurement_cov_at(x_pred, u))  # Σv at x_{k|k-1}
    H = ops.from_batch_first(system.jac_h(x_pred, u))  # (p, n)
    HS = ops.mm(H, cov)  # H Σ  (p, n)
    S = ops.add(ops.mm(HS, ops.t(H)), R)  # (p, p)
    gain_t = ops.solve_spd(S, HS)  # Ωᵀ = S⁻¹ H Σ  (p, n), Σ symmetric
    gain = ops.t(gain_t)  # Ω (n, p)
    G = ops.eye_minus(ops.mm(gain, H))
    # (I − ΩH)Σ as Σ − Ω(HΣ): HΣ is at hand, and the rounding is that of forming I − ΩH
    cov_filt = ops.add(ops.symmetric_product(ops.sub(cov, ops.mm(gain, HS)), G),
                       ops.sandwich(gain, R))
    if y is None:
        return mean, cov_filt
    innovation = ops.sub(ops.col_from_batch_first(y), ops.apply_h(system, mean, u))
    return ops.add(mean, ops.mm(gain, innovation)), cov_filt


def predict_ops(ops, system: System, mean_filt, cov_filt, u: Tensor):
    """The time update on backend ``ops``, unchecked: (x_{k|k}, Σ_{k|k}) and u_k ->
    (x_{k+1|k}, Σ_{k+1|k}), linearised at x_{k|k}."""
    x_filt = ops.col_to_batch_first(mean_filt)
    W = ops.from_batch_first(system.process_cov.to(x_filt).expand(x_filt.shape[0], -1, -1))
    F = ops.from_batch_first(system.jac_f(x_filt, u))
    return ops.apply_f(system, mean_filt, u), ops.add(ops.sandwich(F, cov_filt), W)


def update_predict_ops(ops, system: System, mean, cov, u: Tensor, y: Tensor | None):
    """One unchecked eKF step on backend ``ops``: :func:`update_ops`, then :func:`predict_ops`.
    Returns (x_{k|k}, x_{k+1|k}, Σ_{k+1|k}) in the backend's form: the rollouts' kernels and
    the differentiable loops (MPC, policy search) call it."""
    mean_filt, cov_filt = update_ops(ops, system, mean, cov, u, y)
    mean_next, cov_next = predict_ops(ops, system, mean_filt, cov_filt, u)
    return mean_filt, mean_next, cov_next


def _batch_first(fn, system: System, mean: Tensor, cov: Tensor, *args):
    """``fn`` (an ``*_ops`` step) on batch-first tensors (B, n), (B, n, n), the backend of
    :func:`deepksoc._linalg.ops_for`."""
    ops = _linalg.ops_for(system.state_dim, system.output_dim)
    mean, cov = fn(ops, system, ops.col_from_batch_first(mean), ops.from_batch_first(cov), *args)
    return ops.col_to_batch_first(mean), ops.to_batch_first(cov)


def update(system: System, mean: Tensor, cov: Tensor, u: Tensor, y: Tensor | None):
    """:func:`update_ops` on batch-first tensors: (x_{k|k} (B, n), Σ_{k|k} (B, n, n))."""
    return _batch_first(update_ops, system, mean, cov, u, y)


def predict(system: System, mean: Tensor, cov: Tensor, u: Tensor):
    """:func:`predict_ops` on batch-first tensors: (x_{k+1|k} (B, n), Σ_{k+1|k} (B, n, n))."""
    return _batch_first(predict_ops, system, mean, cov, u)


def update_predict(
    system: System, mean: Tensor, cov: Tensor, u: Tensor, y: Tensor | None
) -> StepOutput:
    """One unchecked eKF step on batch-first tensors (B, n), (B, n, n). See module docstring."""
    ops = _linalg.ops_for(system.state_dim, system.output_dim)
    mean_filt, mean_next, cov_next = update_predict_ops(
        ops, system, ops.col_from_batch_first(mean), ops.from_batch_first(cov), u, y
    )
    return StepOutput(
        ops.col_to_batch_first(mean_filt),
        ops.col_to_batch_first(mean_next),
        ops.to_batch_first(cov_next),
    )


def innovation(system: System, mean: Tensor, cov: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
    """The eKF's predicted measurement and innovation covariance at (x_{k|k-1}, Σ_{k|k-1}):
    ŷ = h(x, u) (B, p), S = H Σ Hᵀ + Σv (B, p, p), H = ∂h/∂x at x. Unchecked (metrics)."""
    H = system.jac_h(mean, u)
    S = H @ cov @ H.transpose(-1, -2) + system.measurement_cov_at(mean, u)
    return system.h(mean, u), S


def step(
    system: System,
    mean: Tensor,
    cov: Tensor,
    u: Tensor,
    y: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """One checked eKF step for a batch of filters.

    Args:
        system: the plant.
        mean: x_{k|k-1} (B, n).
        cov: Σ_{k|k-1} (B, n, n), symmetric positive definite.
        u: u_k (B, m).
        y: y_k (B, p), or None for the certainty-equivalence step (zero innovation).
    Returns:
        (x_{k+1|k} (B, n), Σ_{k+1|k} (B, n, n)).
    Raises:
        ShapeError, NonFiniteError, CovarianceError on bad input;
        FilterDivergenceError naming the trajectories whose Σ_{k+1|k} is not
        positive definite or whose mean is not finite.
    """
    check_step_inputs(system, mean, cov, u, y)
    out = update_predict(system, mean, cov, u, y)
    raise_if_diverged(out.mean_next, out.cov_next, step_index=None)
    return out.mean_next, out.cov_next


def check_step_inputs(system: System, mean: Tensor, cov: Tensor, u: Tensor, y: Tensor | None) -> None:
    """The checks every filter's step applies to its inputs (shapes, finiteness, Σ SPD)."""
    n, m, p = system.state_dim, system.input_dim, system.output_dim
    checks.shape("mean", mean, (None, n))
    B = mean.shape[0]
    checks.shape("cov", cov, (B, n, n))
    checks.shape("u", u, (B, m))
    checks.finite("mean", mean)
    checks.finite("u", u)
    checks.spd_batch("cov", cov)
    if y is not None:
        checks.shape("y", y, (B, p))
        checks.finite("y", y)


def raise_if_diverged(mean: Tensor, cov: Tensor, step_index: int | None, filter_name: str = "eKF") -> None:
    """FilterDivergenceError if any trajectory's mean is non-finite or Σ not positive definite."""
    _, info = torch.linalg.cholesky_ex(cov)
    bad = (info != 0) | ~torch.isfinite(mean).all(-1) | ~torch.isfinite(cov).all((-1, -2))
    if bool(bad.any()):
        idx = bad.nonzero().flatten().tolist()
        at = "" if step_index is None else f" at step {step_index}"
        raise FilterDivergenceError(
            f"{filter_name} diverged{at}: the predicted covariance lost positive definiteness (or the "
            f"mean became non-finite) in {len(idx)} of {bad.numel()} trajectories: "
            f"trajectories {idx[:10]}{' ...' if len(idx) > 10 else ''}",
            trajectories=idx,
            steps=[step_index] * len(idx) if step_index is not None else [],
        )
