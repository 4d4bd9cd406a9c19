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
    fallback_steps             the fraction of steps at which a scheduled policy used its
                               fallback gain (no stabilising Riccati solution at the belief;
                               :mod:`deepksoc.policies.scheduled`); 0 for a policy that has none

x̂ = x_{k|k-1} and Σ = Σ_{k|k-1} are the filter's; Q, R the evaluation's cost's (``cost.Q``,
``cost.R``), Q_d, R_d those of the policy's design. A diverged run gets NaN in every metric.
"""

from __future__ import annotations

import torch
from torch import Tensor

from deepksoc import simulate
from deepksoc._linalg import ordered_sum
from deepksoc.costs import Cost, Objective
from deepksoc.options import Weighting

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
    "fallback_steps",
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
    written out entry by entry (:func:`_mahalanobis_coords`), each a batched elementwise
    operation."""
    q = M.shape[-1]
    return _mahalanobis_coords([v[..., i] for i in range(q)],
                               {(i, j): M[..., i, j] for i in range(q) for j in range(i + 1)})


# -- the records as coordinates -------------------------------------------------------------
# The closed loop writes its records time-major (T, ·, B); its batch-first tensors are views.
# Every metric below works on coordinates, each a (T, B) view contiguous along the batch, so a
# reduction never strides across the state (batch-first, vᵀMv over 10⁶ seed-steps took 40 ms).


def _coords(t: Tensor) -> list[Tensor]:
    """A batch-first record (B, T, q) -> its q coordinates, each (T, B)."""
    return [t[..., i].T for i in range(t.shape[-1])]


def _scaled(t: Tensor, s: float) -> Tensor:
    return t if s == 1.0 else t * s


def _quadratic(v: list[Tensor], M: Tensor) -> Tensor:
    """vᵀMv from v's coordinates (each (T, B)) and a square M, its zero entries skipped."""
    m = M.tolist()
    terms = []
    for i in range(len(v)):
        if m[i][i]:
            terms.append(_scaled(v[i] * v[i], m[i][i]))
        for j in range(i):
            if m[i][j] + m[j][i]:
                terms.append(_scaled(v[i] * v[j], m[i][j] + m[j][i]))
    return ordered_sum(terms) if terms else torch.zeros_like(v[0])


def _trace_product(M: Tensor, cov: dict[tuple[int, int], Tensor]) -> Tensor:
    """tr(MΣ) from Σ's lower-triangle entries ``cov[i, j]`` (i ≥ j), M square."""
    m = M.tolist()
    terms = [_scaled(cov[i, j], m[i][j] + m[j][i] if i != j else m[i][i])
             for i, j in cov if (m[i][j] + m[j][i] if i != j else m[i][i])]
    return ordered_sum(terms) if terms else torch.zeros_like(next(iter(cov.values())))


def _trace(cov: dict[tuple[int, int], Tensor], n: int) -> Tensor:
    return ordered_sum(cov[i, i] for i in range(n))


def _time_average(stage: Tensor, terminal: Tensor | None = None) -> Tensor:
    """(1/N)[Σ_{k<N} stage_k (+ terminal)] over the time (first) dimension -> (B,)."""
    total = stage.sum(0)
    return (total if terminal is None else total + terminal) / stage.shape[0]


def _mahalanobis_coords(v: list[Tensor], M: dict[tuple[int, int], Tensor]) -> Tensor:
    """vᵀM⁻¹v from v's coordinates and M's lower-triangle entries ``M[i, j]`` (i ≥ j), all of
    one shape; NaN where M is not positive definite: a pivot that is not positive (or not
    finite) marks it, as LAPACK's does."""
    q = len(v)
    if q > UNROLLED_MAX:
        full = torch.stack([torch.stack([M[max(i, j), min(i, j)] for j in range(q)], -1)
                            for i in range(q)], -2)
        return _mahalanobis(torch.stack(v, -1), full)
    low: dict[tuple[int, int], Tensor] = {}
    bad = torch.zeros(v[0].shape, dtype=torch.bool)
    z: list[Tensor] = []
    for i in range(q):
        for j in range(i + 1):
            acc = M[i, j]
            if j:
                acc = acc - ordered_sum(low[i, k] * low[j, k] for k in range(j))
            if i == j:
                bad |= ~(acc > 0)
                low[i, i] = torch.sqrt(torch.where(acc > 0, acc, torch.ones_like(acc)))
            else:
                low[i, j] = acc / low[j, j]
        rest = v[i] - ordered_sum(low[i, k] * z[k] for k in range(i)) if i else v[i]
        z.append(rest / low[i, i])
    out = ordered_sum(zi * zi for zi in z)
    return torch.where(bad, torch.full_like(out, float("nan")), out)


def consistency(run: simulate.ClosedLoop) -> dict[str, Tensor]:
    """Per-seed NEES, NIS and error-to-trace (module docstring) of the run's filter."""
    n, N = run.x.shape[-1], run.u.shape[1]
    x, mean = _coords(run.x), run.mean_rows
    cov = {ij: c[:N] for ij, c in run.cov_entries.items()}
    e = [mean[i][:N] - x[i][:N] for i in range(n)]
    y = _coords(run.y)
    ok = torch.isfinite(ordered_sum(e)) & torch.isfinite(ordered_sum(y))  # (N, B): diverged steps out
    e = [torch.nan_to_num(ei) for ei in e]
    y_hat, S = run.innovation_by_step
    p = len(y)
    nu = [torch.nan_to_num(y[i]) - y_hat[..., i] for i in range(p)]
    nis = _mahalanobis_coords(nu, {(i, j): S[..., i, j] for i in range(p) for j in range(i + 1)})
    nees = _mahalanobis_coords(e, cov)
    err = ordered_sum(ei * ei for ei in e)
    tr = _trace(cov, n)
    return {"nees": torch.where(ok, nees, torch.nan).mean(0),
            "nis": torch.where(ok, nis, torch.nan).mean(0),
            "error_to_trace": err.sum(0) / tr.sum(0)}


def _belief_state_cost(cost: Cost, mean: list[Tensor], cov: dict, Q: Tensor) -> Tensor:
    """:meth:`Cost.belief_state_cost` on coordinates, (T+1, B)."""
    w = cost.uncertainty_weight
    if cost.weighting is Weighting.reference:
        return _scaled(_trace(cov, len(mean)), w)
    return _quadratic(mean, Q) + _scaled(_trace_product(Q, cov), w)


def design_objective(run: simulate.ClosedLoop, objective: Objective | None) -> tuple[Tensor, Tensor]:
    """(objective (B,), w (B,)) of a policy's :class:`~deepksoc.costs.Objective` (or None)."""
    B, N, m = run.u.shape
    nan = torch.full((B,), float("nan"), dtype=run.x.dtype)
    if objective is None:
        return nan, nan
    cost = objective.cost
    R = cost.input_weight(m)
    control = _quadratic(_coords(run.u), R)
    if objective.on_true_state:
        state = _quadratic(_coords(run.x), cost.state_weight(run.x.shape[-1]))
    else:
        state = _belief_state_cost(cost, run.mean_rows, run.cov_entries,
                                   cost.state_weight(run.x.shape[-1]))
    value = _time_average(state[:N] + control, state[N])
    return value, torch.full_like(value, cost.uncertainty_weight)


def run_metrics(system, run: simulate.ClosedLoop, cost: Cost, objective: Objective | None = None,
                posterior=None) -> dict[str, Tensor]:
    """Per-seed metrics (B,) of a closed-loop run (module docstring); NaN for diverged seeds.

    ``cost``: the evaluation's (its Q and R weigh the realised and wide-sense costs);
    ``objective``: what the policy's design minimised; ``posterior``: the (mean (B, N, n), cov
    (B, N, n, n)) of a posterior yardstick run on the same measurements
    (:func:`deepksoc.pf.bootstrap`), or None.
    """
    N, n = run.u.shape[1], system.state_dim
    Q, R = cost.state_weight(n), cost.input_weight(system.input_dim)
    x, u, mean, cov = _coords(run.x), _coords(run.u), run.mean_rows, run.cov_entries
    tr_q = _trace_product(Q, cov)
    est = _quadratic(mean, Q) + tr_q
    state = _quadratic(x, Q)
    control = _quadratic(u, R)
    err = ordered_sum((mean[i][:N] - x[i][:N]) ** 2 for i in range(n))
    objective_value, objective_w = design_objective(run, objective)
    if cost.terminal_Q is not None:  # x_N weighed by its own Q_N
        QN = cost.terminal_weight(n)
        state_N = _quadratic([r[N:] for r in x], QN)[0]
        est_N = (_quadratic([r[N:] for r in mean], QN) + _trace_product(
            QN, {k: v[N:] for k, v in cov.items()}))[0]
    else:
        state_N, est_N = state[N], est[N]
    out = {
        "realised_cost": _time_average(state[:N] + control, state_N),
        "wide_sense_cost": _time_average(est[:N] + control, est_N),
        "design_objective": objective_value,
        "design_weight": objective_w,
        "reference_cost": _time_average(tr_q[:N] + control),
        "estimation_error": _time_average(err),
        "estimation_error_per_entry": _time_average(err) / n,
        "trace_cov": _time_average(_trace(cov, n)[:N]),
    }
    out.update(consistency(run))
    B = run.x.shape[0]
    if posterior is None:
        out["posterior_error"] = out["posterior_trace"] = torch.full((B,), float("nan"),
                                                                     dtype=run.x.dtype)
    else:
        pm, pc = posterior
        out["posterior_error"] = ((pm[:, :N] - run.x[:, :N]) ** 2).sum(-1).mean(1)
        out["posterior_trace"] = torch.diagonal(pc[:, :N], dim1=-2, dim2=-1).sum(-1).mean(1)
    out["online_compute"] = torch.full((B,), float(run.policy_seconds.median()) / B,
                                       dtype=run.x.dtype)
    counts = run.fallbacks
    out["fallback_steps"] = (torch.zeros(B, dtype=run.x.dtype) if counts is None
                             else counts.to(run.x.dtype) / N)
    # time-major (N·B, n): the region's mask comes back as (N, B) coordinates
    region = system.informative(run.x[:, :N].transpose(0, 1).reshape(-1, n))
    if region is None:
        out["frac_observable"] = torch.full((B,), float("nan"), dtype=run.x.dtype)
    else:
        out["frac_observable"] = _time_average(region.reshape(N, B).to(run.x.dtype))
    bad = run.diverged >= 0
    for k in out:
        out[k] = torch.where(bad, torch.full_like(out[k], float("nan")), out[k])
    return out
