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

These are the updates on a backend of :mod:`deepksoc._linalg` (pure tensor code, safe to
``torch.compile``); :class:`deepksoc.filters.EKF` is the filter that steps them
(``EKF().step(system, mean, cov, u, y)``, checked; ``transition``, unchecked).

The Joseph form keeps Σ symmetric positive semi-definite under rounding, where
the short form (I − ΩH)Σ can lose definiteness (and where, with Σ ≫ Σv, its
expansion Σ − ΩHΣ − (ΩHΣ)ᵀ + ΩSΩᵀ cancels to rounding noise). Both covariances
are exactly symmetric: each is a product known to be symmetric (plus a covariance),
of which the unrolled backend computes the lower triangle only and the dense one
symmetrises the whole.
"""

from __future__ import annotations

from torch import Tensor

from deepksoc.systems.base import System


def update_ops(ops, system: System, mean, cov, u: Tensor, y: Tensor | None,
               innovation: bool = False):
    """The measurement update on backend ``ops`` (see :mod:`deepksoc._linalg`), unchecked:
    (x_{k|k-1}, Σ_{k|k-1}) and y_k -> (x_{k|k}, Σ_{k|k}), linearised at x_{k|k-1}; with
    ``innovation`` also the predicted measurement ŷ (a column) and S, in the backend's form.

    ``mean`` is a column matrix and ``cov`` a matrix in the backend's form; u (B, m) and y
    (B, p) are batch-first tensors (y None: the certainty-equivalence update, x_{k|k} =
    x_{k|k-1}). Pure tensor code: safe to ``torch.compile``.
    """
    gain, cov_filt, S = gain_ops(ops, system, mean, cov, u)
    if y is None and not innovation:
        return mean, cov_filt
    y_hat = ops.apply_h(system, mean, u)
    mean_filt = mean if y is None else ops.add(mean, ops.mm(gain, ops.sub(
        ops.col_from_batch_first(y), y_hat)))
    return (mean_filt, cov_filt, y_hat, S) if innovation else (mean_filt, cov_filt)


def gain_ops(ops, system: System, mean, cov, u: Tensor):
    """The measurement update's parts that do not depend on y, on backend ``ops``: (Ω (n, p),
    Σ_{k|k}, S), linearised at x_{k|k-1} (``mean``, a column; ``cov`` in the backend's form)."""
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
    return gain, cov_filt, S


def predict_ops(ops, system: System, mean_filt, cov_filt, u: Tensor):
    """The time update on backend ``ops``, unchecked: (x_{k|k}, Σ_{k|k}) and u_k ->
    (x_{k+1|k}, Σ_{k+1|k}), linearised at x_{k|k}."""
    x_filt = ops.col_to_batch_first(mean_filt)
    W = ops.from_batch_first(system.process_cov.to(x_filt).expand(x_filt.shape[0], -1, -1))
    F = ops.from_batch_first(system.jac_f(x_filt, u))
    return ops.apply_f(system, mean_filt, u), ops.add(ops.sandwich(F, cov_filt), W)


def innovation(system: System, mean: Tensor, cov: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
    """The eKF's predicted measurement and innovation covariance at (x_{k|k-1}, Σ_{k|k-1}):
    ŷ = h(x, u) (B, p), S = H Σ Hᵀ + Σv (B, p, p), H = ∂h/∂x at x. Unchecked (metrics)."""
    H = system.jac_h(mean, u)
    S = H @ cov @ H.transpose(-1, -2) + system.measurement_cov_at(mean, u)
    return system.h(mean, u), S
