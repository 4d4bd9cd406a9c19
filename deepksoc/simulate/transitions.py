"""The information-state steps the rollouts run, for any filter of :mod:`deepksoc.filters`.

The rollouts carry η in batch-last layout (d, B): the Cholesky factor is what the dataset
stores anyway, Σ = L Lᵀ is a few multiplications to rebuild, and one (d, B) tensor in and
out per step is the least memory traffic a step can have. ``ops`` is the backend of
:mod:`deepksoc._linalg`; the compiled kernels use the scalar one.
"""

from __future__ import annotations

import torch
from torch import Tensor

from deepksoc import _linalg, checks
from deepksoc.simulate import noise
from deepksoc.systems.base import System


def _eta_to_state(ops, eta_t: Tensor, n: int):
    """(d, B) -> (mean column, Σ) in the backend's form."""
    if ops is _linalg.DENSE:
        mean = eta_t[:n].T.unsqueeze(-1)
        low = _linalg.unvech(eta_t[n:].T, n)
        return mean, low @ low.transpose(-1, -2)
    rows, cols = _linalg.vech_indices(n)
    low = {(i, j): eta_t[n + t] for t, (i, j) in enumerate(zip(rows, cols))}
    cov = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            acc = low[(i, 0)] * low[(j, 0)]
            for k in range(1, j + 1):
                acc = acc + low[(i, k)] * low[(j, k)]
            cov[i][j] = acc
            cov[j][i] = acc
    return _linalg.Column([[eta_t[i]] for i in range(n)], eta_t[:n].T), cov


def _state_to_eta(ops, mean, cov) -> Tensor:
    """(mean column, Σ) in the backend's form -> η (d, B); NaN entries where Σ is not PD."""
    if ops is _linalg.DENSE:
        return torch.cat([mean.squeeze(-1), ops.chol_vech(cov)], -1).T
    return torch.stack(_eta_rows(ops, mean, cov), 0)


def _eta_rows(ops, mean, cov) -> list[Tensor]:
    """Scalar backend: (mean column, Σ) -> the d rows (B,) of η."""
    n = len(mean)
    low = ops.cholesky(cov)
    rows, cols = _linalg.vech_indices(n)
    return [r[0] for r in mean] + [low[(i, j)] for i, j in zip(rows, cols)]


def ce_inputs_into(ops, system: System, mean0: Tensor, cov0: Tensor, u: Tensor, u_t: Tensor,
                   *eta0_rows: Tensor) -> Tensor:
    """Step zero of a compiled CE rollout, scalar backend, in one pass over its inputs: η₀ =
    [x₀, vech chol Σ₀] into ``eta0_rows`` (B,) and u (B, T, m) time-major into ``u_t``.

    Returns the screen of the checks the eager path makes: [the sum of x₀, Σ₀, u and η₀
    (non-finite where an entry is NaN or inf or a Σ₀ is not positive definite), the largest
    :func:`checks.asymmetry_excess` of Σ₀ (> 0 where one is refused)]. The caller runs the eager
    checks, which name the culprit, only where the screen fails."""
    n = system.state_dim
    low = ops.cholesky(ops.from_batch_first(cov0))
    rows, cols = _linalg.vech_indices(n)
    values = [mean0[:, i] for i in range(n)] + [low[(i, j)] for i, j in zip(rows, cols)]
    total = values[0]
    for dst, value in zip(eta0_rows, values, strict=True):
        dst.copy_(value)
    for value in values[1:]:
        total = total + value
    u_t.copy_(u.permute(1, 2, 0))
    return torch.stack([total.sum() + cov0.sum() + u.sum(),
                        checks.asymmetry_excess(cov0).amax()])


def ce_eta_step(ops, filt, system: System, eta_t: Tensor, u_t: Tensor) -> Tensor:
    """Certainty-equivalence step of η under filter ``filt`` (eq. 9):
    η_k (d, B), u_k (m, B) -> η_{k+1} (d, B)."""
    mean, cov = _eta_to_state(ops, eta_t, system.state_dim)
    _, mean_next, cov_next = filt.transition_ops(ops, system, mean, cov, u_t.T, None)
    return _state_to_eta(ops, mean_next, cov_next)


def spread_step(filt) -> float:
    """The measurement offset (in innovation standard deviations) G is differenced over: 1 where
    the step's mean is affine in y (current timing, an update affine in y: exact), a tangent's
    1e-3 otherwise."""
    return 1.0 if filt.timing == "current" and filt.update_affine_in_y else 1e-3


def spread_eta_step(ops, filt, system: System, eta_t: Tensor, u_t: Tensor) -> Tensor:
    """The belief's stochastic transition in parts (:meth:`GaussianFilter.belief_transition`),
    batch last: η_k (d, B), u_k (m, B) -> (d + n·p, B), the CE step g's rows, then column by
    column the spread G's mean rows, the next mean at y = ŷ + s·L_S e_i less the CE mean, over s
    (:func:`spread_step`), L_S the innovation covariance's lower Cholesky factor (NaN where S is
    not positive definite). The planners' model of the belief (belief iLQG), fused where
    compiled: the measurement branches share the step's prediction and gain."""
    n, p = system.state_dim, system.output_dim
    mean, cov = _eta_to_state(ops, eta_t, n)
    u = u_t.T
    _, mean_ce, cov_ce, y_hat, S = filt.transition_ops(ops, system, mean, cov, u, None,
                                                       innovation=True)
    rows = _eta_rows(ops, mean_ce, cov_ce) if ops is _linalg.SCALAR else \
        list(_state_to_eta(ops, mean_ce, cov_ce))
    y_hat = ops.col_to_batch_first(y_hat)  # (B, p)
    if ops is _linalg.SCALAR:
        low = ops.cholesky(S)
        column = lambda i: torch.stack([low[(j, i)] if j >= i else torch.zeros_like(y_hat[:, 0])  # noqa: E731
                                        for j in range(p)], -1)
    else:
        factor, info = torch.linalg.cholesky_ex(S)
        factor = torch.where((info != 0)[:, None, None], torch.full_like(factor, float("nan")),
                             factor)
        column = lambda i: factor[:, :, i]  # noqa: E731
    s = spread_step(filt)
    ce_rows = ops.col_to_batch_first(mean_ce).T  # (n, B)
    for i in range(p):
        _, mean_i, _ = filt.transition_ops(ops, system, mean, cov, u, y_hat + s * column(i))
        rows.extend((ops.col_to_batch_first(mean_i).T - ce_rows) / s)
    return torch.stack(rows, 0)


def ce_eta_step_into(ops, filt, system: System, eta_t: Tensor, u_t: Tensor, out_t: Tensor) -> None:
    """:func:`ce_eta_step` writing η_{k+1} into ``out_t`` (d, B)."""
    out_t.copy_(ce_eta_step(ops, filt, system, eta_t, u_t))


def ce_eta_step_into_rows(ops, filt, system: System, eta_t: Tensor, u_t: Tensor,
                          *out_rows: Tensor) -> Tensor:
    """:func:`ce_eta_step` writing row i of η_{k+1} into ``out_rows[i]`` (B,), scalar backend;
    returns the sum of η_{k+1}, non-finite where an entry is (the rollout's divergence screen,
    reduced in the same pass).

    Compiled, each row is its own graph output, so the fused loop stores it straight into the
    dataset buffer; a stacked η₊ copied into ``out_t`` costs a temporary written and read back
    (inductor realises a stack of more than eight rows as its own buffer)."""
    mean, cov = _eta_to_state(ops, eta_t, system.state_dim)
    _, mean_next, cov_next = filt.transition_ops(ops, system, mean, cov, u_t.T, None)
    rows = _eta_rows(ops, mean_next, cov_next)
    for dst, row in zip(out_rows, rows, strict=True):
        dst.copy_(row)
    total = rows[0]
    for row in rows[1:]:
        total = total + row
    return total.sum()


def measured_eta_step(
    ops, filt, system: System, x_t: Tensor, eta_t: Tensor, u_t: Tensor, w_t: Tensor, v_t: Tensor
) -> tuple[Tensor, ...]:
    """Closed-loop step: plant and filter ``filt`` on the real measurement (y_k = h(x_k, u_k) +
    v_k; under current timing y_{k+1} = h(x_{k+1}, u_k) + v_k, :mod:`deepksoc.filters`).

    x_k (n, B) true state, η_k (d, B) the belief the policy read, u_k (m, B),
    w_k (n, B), v_k (p, B) -> (x_{k+1} (n, B), η_{k+1} (d, B), x_{k|k} (n, B), ŷ (p, B),
    S (p, p, B)): ŷ and S the update's predicted measurement and innovation covariance, kept
    for the metrics' NIS (recomputing them from η after the loop cost a third of an
    evaluation). For a system with state-dependent Σv, v_k holds standard normal draws,
    scaled here at the true state.
    """
    u = u_t.T
    if ops is _linalg.SCALAR and not system.state_dependent_noise:
        # coordinate by coordinate: no (B, n) temporaries (System.f_rows)
        x_rows = list(x_t)
        x_next = torch.stack([f + w for f, w in zip(system.f_rows(x_rows, u), w_t)], 0)
        measured = list(x_next) if filt.timing == "current" else x_rows
        y = torch.stack([h + v for h, v in zip(system.h_rows(measured, u), v_t)], 0).T
    else:
        x = x_t.T
        x_next = system.f(x, u).T + w_t
        # current timing: y_{k+1} at x_{k+1} under u_k, the next decision's measurement
        y = measurement(system, x_next.T if filt.timing == "current" else x, u, v_t.T)
    mean, cov = _eta_to_state(ops, eta_t, system.state_dim)
    mean_filt, mean_next, cov_next, y_hat, S = filt.transition_ops(ops, system, mean, cov, u, y,
                                                                   innovation=True)
    return (x_next, _state_to_eta(ops, mean_next, cov_next), ops.col_to_batch_first(mean_filt).T,
            ops.to_batch_last(y_hat)[:, 0], ops.to_batch_last(S))


def measurement(system: System, x: Tensor, u: Tensor, v: Tensor) -> Tensor:
    """y = h(x, u) + v (B, p) from v (B, p): the draw itself, or standard normal draws scaled at
    x for a system with state-dependent Σv."""
    if system.state_dependent_noise:
        v = noise.scale_measurement_noise(system, x, u, v)
    return system.h(x, u) + v


def measured_policy_step(ops, filt, system: System, x_t: Tensor, eta_t: Tensor, table: Tensor,
                         column: Tensor, w_t: Tensor, v_t: Tensor) -> tuple[Tensor, ...]:
    """:func:`measured_eta_step` with the policy inside: u_k = −K_b [η_k; x_k; 1] for trajectory
    b, K_b = ``table[..., column[b]]`` (m, d + n + 1) (several affine policies in one batch).
    Returns (x_{k+1}, η_{k+1}, x_{k|k}, ŷ, S, u_k (m, B))."""
    K = table[..., column]  # (m, d + n + 1, B)
    d = eta_t.shape[0]
    u_t = -((K[:, :d] * eta_t[None]).sum(1) + (K[:, d:-1] * x_t[None]).sum(1) + K[:, -1])
    return (*measured_eta_step(ops, filt, system, x_t, eta_t, u_t, w_t, v_t), u_t)
