"""Per-seed metrics of a closed-loop run, time-averaged over k = 0..N−1 (eq. 3 and eq. 4 add the
terminal term /N):

    realised_cost              (1/N)[x_NᵀQx_N + Σ x_kᵀQx_k + u_kᵀRu_k]   true state (eq. 3)
    wide_sense_cost            (1/N)[terminal + Σ x̂ᵀQx̂ + tr(QΣ) + uᵀRu]  filter's view (eq. 4)
    design_objective           the objective the policy's design minimises, on the same run:
                               (1/N)[terminal + Σ x̂ᵀQ_d x̂ + w·tr(Q_d Σ) + uᵀR_d u] for SOC-LQR
                               with the paper weighting (w·tr Σ + uᵀR_d u for the reference one),
                               w = 0 for CE-LQR, the realised cost for full information, NaN
                               for a policy without a design
    design_weight              that w
    reference_cost             (1/N) Σ tr(QΣ_{k|k-1}) + uᵀRu         Table 1's "achieved cost"
    estimation_error           (1/N) Σ ‖x_{k|k-1} − x_k‖²
    estimation_error_per_entry estimation_error / n                   the authors' ε
    trace_cov                  (1/N) Σ tr Σ_{k|k-1}
    frac_observable            fraction of steps with the true state in the system's
                               informative region (paper: Σx ≥ 3); NaN if it has none
    nees                       (1/N) Σ e_kᵀ Σ_{k|k-1}⁻¹ e_k, e_k = x_{k|k-1} − x_k: n for a
                               consistent filter (normalised estimation error squared)
    nis                        (1/N) Σ ν_kᵀ S_k⁻¹ ν_k, ν_k = y_k − ŷ_k, with ŷ_k and S_k the
                               running filter's predicted measurement and innovation covariance
                               (eKF: h(x̂), H Σ Hᵀ + Σv; UKF: sigma-point moments): p for a
                               consistent filter
    error_to_trace             (Σ ‖e_k‖²) / (Σ tr Σ_{k|k-1}): 1 when the filter's own
                               uncertainty matches its error, < 1 over-cautious, > 1 overconfident
    posterior_error            (1/N) Σ ‖x̄_k − x_k‖², x̄_k the mean of a bootstrap particle filter
                               on the same measurements (≈ the Bayes predictive posterior,
                               ``eval.posterior=pf``); NaN when no posterior is run
    posterior_trace            (1/N) Σ tr of the particles' covariance; NaN likewise
    online_compute             the policy's wall time per step per trajectory, in seconds: the
                               median over steps of its call's time for the whole batch / B
                               (every seed of a run gets the run's value)

x̂ = x_{k|k-1} and Σ = Σ_{k|k-1} are the filter's; Q, R the evaluation's cost's (``cost.Q``,
``cost.R``), Q_d, R_d those of the policy's design. A diverged run gets NaN in every metric.
"""

from __future__ import annotations

import torch
from torch import Tensor

from deepksoc import simulate
from deepksoc.costs import Cost, Objective, quadratic, trace_product

METRICS = (
    "realised_cost",
    "wide_sense_cost",
    "design_objective",
    "design_weight",
    "reference_cost",
    "estimation_error",
    "estimation_error_per_entry",
    "trace_cov",
    "frac_observable",
    "nees",
    "nis",
    "error_to_trace",
    "posterior_error",
    "posterior_trace",
    "online_compute",
)


# Up to this size the Mahalanobis norm factorises M entry by entry over the whole batch:
# LAPACK's batched Cholesky and triangular solve of 10⁶ 3×3 matrices took 0.3 s of an
# evaluation's 0.75 s of metrics per policy (1000 seeds × 1000 steps), the unrolled one 0.03 s.
UNROLLED_MAX = 4


def _mahalanobis(v: Tensor, M: Tensor) -> Tensor:
    """vᵀ M⁻¹ v for v (..., q), M (..., q, q) SPD; NaN where M is not positive definite."""
    if M.shape[-1] <= UNROLLED_MAX:
        return _mahalanobis_unrolled(v, M)
    low, info = torch.linalg.cholesky_ex(M)
    eye = torch.eye(M.shape[-1], dtype=M.dtype).expand_as(M)
    low = torch.where((info != 0)[..., None, None], eye, low)
    z = torch.linalg.solve_triangular(low, v[..., None], upper=False)[..., 0]
    return torch.where(info != 0, torch.full_like(z[..., 0], float("nan")), (z * z).sum(-1))


def _mahalanobis_unrolled(v: Tensor, M: Tensor) -> Tensor:
    """:func:`_mahalanobis` by the Cholesky–Banachiewicz recursion and forward substitution
    written out entry by entry, each a batched elementwise operation; a pivot that is not
    positive (or not finite) marks M as not positive definite, as LAPACK's does."""
    q = M.shape[-1]
    low: dict[tuple[int, int], Tensor] = {}
    bad = torch.zeros(M.shape[:-2], dtype=torch.bool)
    z: list[Tensor] = []
    for i in range(q):
        for j in range(i + 1):
            acc = M[..., i, j]
            if j:
                acc = acc - _sum_of(low[i, k] * low[j, k] for k in range(j))
            if i == j:
                bad |= ~(acc > 0)
                low[i, i] = torch.sqrt(torch.where(acc > 0, acc, torch.ones_like(acc)))
            else:
                low[i, j] = acc / low[j, j]
        rest = v[..., i] - _sum_of(low[i, k] * z[k] for k in range(i)) if i else v[..., i]
        z.append(rest / low[i, i])
    out = _sum_of(zi * zi for zi in z)
    return torch.where(bad, torch.full_like(out, float("nan")), out)


def _sum_of(terms) -> Tensor:
    """t₀ + t₁ + … in that order (builtin sum would start from a zero tensor)."""
    terms = iter(terms)
    total = next(terms)
    for t in terms:
        total = total + t
    return total


def consistency(run: simulate.ClosedLoop) -> dict[str, Tensor]:
    """Per-seed NEES, NIS and error-to-trace (module docstring) of the run's filter."""
    x, y = run.x, run.y
    N = run.u.shape[1]
    mean, cov = run.mean[:, :N], run.cov[:, :N]
    e = mean - x[:, :N]
    ok = torch.isfinite(e).all(-1) & torch.isfinite(y).all(-1)  # (B, N): diverged steps out
    e, y_ok = torch.nan_to_num(e), torch.nan_to_num(y)
    y_hat, S = run.innovation
    nis = _mahalanobis(y_ok - y_hat, S)
    nees = _mahalanobis(e, cov)
    err = (e * e).sum(-1)
    tr = torch.diagonal(cov, dim1=-2, dim2=-1).sum(-1)
    return {"nees": torch.where(ok, nees, torch.nan).mean(1),
            "nis": torch.where(ok, nis, torch.nan).mean(1),
            "error_to_trace": err.sum(1) / tr.sum(1)}


def design_objective(run: simulate.ClosedLoop, objective: Objective | None) -> tuple[Tensor, Tensor]:
    """(objective (B,), w (B,)) of a policy's :class:`~deepksoc.costs.Objective` (or None)."""
    B, N = run.u.shape[0], run.u.shape[1]
    nan = torch.full((B,), float("nan"), dtype=run.x.dtype)
    if objective is None:
        return nan, nan
    cost = objective.cost
    if objective.on_true_state:
        value = cost.realised(run.x, run.u)
    else:
        state = cost.belief_state_cost(run.mean, run.cov)
        control = quadratic(run.u, cost.input_weight(run.u.shape[-1]))
        value = (state[:, :N].sum(1) + control.sum(1) + state[:, N]) / N
    return value, torch.full_like(value, cost.uncertainty_weight)


def run_metrics(system, run: simulate.ClosedLoop, cost: Cost, objective: Objective | None = None,
                posterior=None) -> dict[str, Tensor]:
    """Per-seed metrics (B,) of a closed-loop run (module docstring); NaN for diverged seeds.

    ``cost``: the evaluation's (its Q and R weigh the realised and wide-sense costs);
    ``objective``: what the policy's design minimised; ``posterior``: the (mean (B, N, n), cov
    (B, N, n, n)) of a posterior yardstick run on the same measurements
    (:func:`deepksoc.pf.bootstrap`), or None.
    """
    x, u = run.x, run.u
    N = u.shape[1]
    n = system.state_dim
    Q, R = cost.state_weight(n), cost.input_weight(system.input_dim)
    mean, cov = run.mean, run.cov
    tr_q = trace_product(Q, cov)
    est = quadratic(mean, Q) + tr_q
    control = quadratic(u, R)
    err = ((mean[:, :N] - x[:, :N]) ** 2).sum(-1)
    objective_value, objective_w = design_objective(run, objective)
    out = {
        "realised_cost": cost.realised(x, u),
        "wide_sense_cost": (est[:, :N].sum(1) + control.sum(1) + est[:, N]) / N,
        "design_objective": objective_value,
        "design_weight": objective_w,
        "reference_cost": (tr_q[:, :N] + control).mean(1),
        "estimation_error": err.mean(1),
        "estimation_error_per_entry": err.mean(1) / n,
        "trace_cov": torch.diagonal(cov[:, :N], dim1=-2, dim2=-1).sum(-1).mean(1),
    }
    out.update(consistency(run))
    if posterior is None:
        out["posterior_error"] = out["posterior_trace"] = torch.full_like(err[:, 0], float("nan"))
    else:
        pm, pc = posterior
        out["posterior_error"] = ((pm[:, :N] - x[:, :N]) ** 2).sum(-1).mean(1)
        out["posterior_trace"] = torch.diagonal(pc[:, :N], dim1=-2, dim2=-1).sum(-1).mean(1)
    B = x.shape[0]
    out["online_compute"] = torch.full((B,), float(run.policy_seconds.median()) / B,
                                       dtype=x.dtype)
    region = system.informative(x[:, :N].reshape(-1, n))
    if region is None:
        out["frac_observable"] = torch.full((x.shape[0],), float("nan"), dtype=x.dtype)
    else:
        out["frac_observable"] = region.reshape(x.shape[0], N).to(x.dtype).mean(1)
    bad = run.diverged >= 0
    for k in out:
        out[k] = torch.where(bad, torch.full_like(out[k], float("nan")), out[k])
    return out
