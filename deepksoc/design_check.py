"""A design that exploits a model error, caught before it runs.

A read-out minimises the cost the lifted model *predicts*; where the model is wrong in a direction
the policy can push (a bilinear coefficient the data never pinned down, a deep encoder off its
data), the design can look cheap and run badly. :func:`ce_gap` rolls the designed policy out twice
from the same validation beliefs for ``horizon`` steps: on the lifted model (Ψ rolled by the model,
the policy fed the belief Ψ decodes to) and on the filter's own certainty-equivalence dynamics (the
real CE step, innovation zero), and compares their wide-sense costs (1/H)Σ x̂ᵀQx̂ + w·tr(QΣ) + uᵀRu.
No noise enters either: what differs is the model alone. An online read-out (SDRE, iLQR, finite
horizon) is also compared with the stationary gain it refines, on the same CE rollout: a
read-out that plans on its model's errors (iLQR on the paper's bilinear fit) can be predicted
badly and run badly without a gap between the two. The design step records the result in the
gain file (``report["ce_check"]``), the evaluation in its summary; above ``design.check.max_gap``
the design step warns, and with ``design.strict=true`` it refuses (a rollout cheaper than the
prediction is recorded, not flagged).
"""

from __future__ import annotations

import math
import warnings

import torch
from torch import Tensor

from deepksoc import checks, info_state, simulate
from deepksoc.costs import Cost, quadratic
from deepksoc.errors import DesignError, FilterDivergenceError


class DesignGapWarning(UserWarning):
    """The lifted model's predicted cost and the CE rollout's differ by more than allowed."""


def ce_gap(policy, model, system, filter, cost: Cost, eta0: Tensor, *, horizon: int,
           baseline=None) -> dict:
    """{"predicted", "rollout", "gap", "horizon", "beliefs"}: the two wide-sense costs (module
    docstring) averaged over the beliefs ``eta0`` (b, d) and the steps, and gap = (rollout −
    predicted) / |predicted| (inf where either is not finite); with ``baseline`` (the stationary
    gain an online read-out refines) also its CE rollout's cost, ``"baseline"``."""
    n = system.state_dim
    R = cost.input_weight(system.input_dim)
    Q = cost.state_weight(n)

    def stage(mean, cov, u):
        return cost.belief_state_cost(mean, cov, Q) + quadratic(u, R)

    with torch.no_grad():
        predicted = _on_model(policy, model, eta0, horizon, stage, n)
        rollout = _on_ce(policy, system, filter, eta0, horizon, stage, n)
        base = None if baseline is None else _on_ce(baseline, system, filter, eta0, horizon,
                                                    stage, n)
    finite = math.isfinite(predicted) and math.isfinite(rollout)
    gap = (rollout - predicted) / max(abs(predicted), 1e-12) if finite else math.inf
    out = {"predicted": predicted, "rollout": rollout, "gap": gap, "horizon": int(horizon),
           "beliefs": int(eta0.shape[0])}
    if base is not None:
        out["baseline"] = base
    return out


def _on_model(policy, model, eta0, horizon, stage, n) -> float:
    policy.reset()
    psi, total = model.encode(eta0.double()), 0.0
    for _ in range(horizon):
        if not bool(torch.isfinite(psi).all()):
            return math.inf
        mean, cov = info_state.decode_unchecked(model.project(psi))
        try:
            u = policy(mean, cov)
        except Exception:  # noqa: BLE001 - a predicted belief no policy can read: no prediction
            return math.inf
        total += float(stage(mean, cov, u).mean())
        psi = model.step(psi, u)
    return total / horizon


def _on_ce(policy, system, filter, eta0, horizon, stage, n) -> float:
    mean, cov = info_state.decode(eta0.double())
    try:
        run = simulate.rollout_policy(system, policy, mean, cov, horizon, filter=filter,
                                      compile=False)
    except FilterDivergenceError:  # the CE closed loop diverged: no finite cost
        return math.inf
    mean_k, cov_k = info_state.decode(run.eta[:, :-1])
    return float(stage(mean_k, cov_k, run.u).mean())


def judged(check: dict, *, max_gap: float, strict: bool, what: str) -> dict:
    """``check`` with ``flagged`` where the CE rollout costs more than the prediction by more
    than ``max_gap`` (relative; a rollout cheaper than predicted is recorded, not flagged: a
    design that runs better than its model says exploits nothing), or more than the baseline's
    (the stationary gain an online read-out refines) by as much: a warning, or with ``strict``
    a DesignError."""
    base = check.get("baseline")
    worse = base is not None and math.isfinite(base) and not check["rollout"] <= (1 + max_gap) * base
    flagged = not check["gap"] <= max_gap or worse
    check = {**check, "flagged": flagged, "max_gap": max_gap}
    if flagged:
        if not check["gap"] <= max_gap:
            why = ("the design may exploit an error of the model"
                   if math.isfinite(check["predicted"])
                   else "the design's closed loop diverges on its own lifted model from some of "
                        "these beliefs")
        else:
            why = (f"the read-out does worse than the stationary gain it refines, whose CE "
                   f"rollout costs {base:.4g}")
        message = (f"{what}: the lifted model predicts a wide-sense cost of "
                   f"{check['predicted']:.4g} for this design, its CE rollout costs "
                   f"{check['rollout']:.4g} (gap {check['gap']:+.3g}, allowed {max_gap:g}, "
                   f"{check['beliefs']} beliefs × {check['horizon']} steps): {why}")
        if strict:
            raise DesignError(message + "; refused (design.strict=true)")
        warnings.warn(message, DesignGapWarning, stacklevel=checks.outside_stacklevel())
    return check
