"""Choosing the design's uncertainty weight w of a lifted model by its closed-loop realised cost
on validation seeds (apart from the evaluation seeds): the one tuner every comparison uses."""

from __future__ import annotations

import logging
import math

import numpy as np

from deepksoc import policies
from deepksoc.costs import Cost
from deepksoc.errors import DesignError
from deepksoc.evaluation.monte_carlo import evaluate

log = logging.getLogger("deepksoc.evaluation")

# the validation seeds' first, apart from every evaluation's (the grid of w and the number of
# seeds are the caller's: conf/benchmark.yaml's weights and val_seeds)
VALIDATION_SEED = 20000


def tune(system, filt, make, cost: Cost, settings: dict, *, grid, n_seeds: int, horizon: int,
         statistic=np.nanmedian, diverged: float = np.nan,
         seed: int = VALIDATION_SEED) -> tuple[float, dict[float, float]]:
    """The value of ``grid`` whose policy ``make(value)`` has the lowest ``statistic`` of the
    realised cost over ``n_seeds`` validation seeds from ``seed`` (a diverged seed counted as
    ``diverged``: NaN leaves it out of a nan-statistic, inf makes it the worst), under the
    evaluation's run ``settings`` (the posterior yardstick left out). Returns (value, {value:
    statistic}: +inf where ``make`` fails with a :class:`~deepksoc.errors.DesignError`; every
    value failing raises the last one)."""
    pols, failed = {}, {}
    for v in grid:
        try:
            pols[f"tuned={v:g}"] = make(v)
        except DesignError as exc:
            log.info("tuning: the design at %g failed (%s); left out", v, exc)
            failed[v] = exc
    if len(failed) == len(grid):
        raise failed[grid[-1]]
    ev = evaluate(system, pols, n_seeds=n_seeds, horizon=horizon, seed=seed, filter=filt,
                  cost=cost, **{**settings, "posterior": "none"})
    columns = {v: ev.column(f"tuned={v:g}", "realised_cost") for v in grid if v not in failed}
    best, scores = best_value(columns, statistic=statistic, diverged=diverged)
    return best, {**scores, **dict.fromkeys(failed, math.inf)}


def best_value(columns: dict, *, statistic=np.nanmedian, diverged: float = np.nan):
    """The value whose per-seed realised costs ``columns[value]`` (the same seeds for every
    value; NaN where a seed diverged) have the lowest ``statistic`` (a diverged seed counted as
    ``diverged``), and {value: statistic}. Ties — every value's mean infinite where each diverges
    on some seed — go to the fewer diverged seeds, then to the lower mean over the seeds where
    every value is finite (the first value of a grid is no choice)."""
    scores = {v: float(statistic(np.where(np.isfinite(c), c, diverged))) for v, c in columns.items()}
    finite = np.all([np.isfinite(c) for c in columns.values()], axis=0)

    def rank(v):
        c = columns[v]
        common = float(c[finite].mean()) if finite.any() else math.inf
        return scores[v], float(np.mean(~np.isfinite(c))), common

    return min(columns, key=rank), scores


def tune_weight(system, filt, model, cost: Cost, settings: dict, *, n_seeds: int, horizon: int,
                grid, discount: float | None = None,
                seed: int = VALIDATION_SEED) -> tuple[float, dict[float, float]]:
    """The w of ``grid`` whose SOC-LQR policy (``model``'s gain designed for
    ``cost.replace(uncertainty_weight=w)``) has the lowest median realised cost over ``n_seeds``
    validation seeds from ``seed``, under the evaluation's run ``settings``
    (:func:`~deepksoc.evaluation.run_settings`; the posterior yardstick left out). Returns
    (w, {w: median})."""
    return tune(system, filt, lambda w: policies.soc_lqr(
        model, cost.replace(uncertainty_weight=w), discount=discount), cost, settings,
                grid=grid, n_seeds=n_seeds, horizon=horizon, seed=seed)


def tuned_soc_lqr(system, filt, models: dict, cost: Cost, settings: dict, *, n_seeds: int,
                  horizon: int, grid, chosen: dict) -> dict:
    """SOC-LQR of each lifted model in ``models`` ({kind: model}) at its own w by
    :func:`tune_weight`, as {"soc_lqr_<kind>": policy}; each tuning goes into
    ``chosen[(filt.label, kind)]`` for :func:`weight_table`."""
    pols = {}
    for kind, model in models.items():
        w, medians = tune_weight(system, filt, model, cost, settings, n_seeds=n_seeds,
                                 horizon=horizon, grid=grid)
        chosen[(filt.label, kind)] = (w, medians)
        pols[f"soc_lqr_{kind}"] = policies.soc_lqr(model, cost.replace(uncertainty_weight=w))
    return pols


def weight_table(chosen: dict, grid) -> str:
    """Markdown of tunings {(filter, model): (w, {w: median})}: one row each, the chosen w last."""
    lines = ["| filter | model | " + " | ".join(f"w = {w:g}" for w in grid) + " | chosen |",
             "|---|---|" + "---:|" * (len(grid) + 1)]
    for (filt, kind), (w, medians) in chosen.items():
        lines.append(f"| {filt} | {kind} | " + " | ".join(f"{medians[v]:.3g}" for v in grid)
                     + f" | {w:g} |")
    return "\n".join(lines)
