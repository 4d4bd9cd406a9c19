"""Does visiting the light pay on light-dark? A hand-made probing policy against CE-LQR.

The probing policy steers the estimate to the light (u = [light, 0] − x̂) while tr Σ exceeds a
threshold, and runs the CE-LQR gain otherwise: the simplest belief feedback that visits the
light when lost. Evaluated with the eKF on the evaluation seeds and settings of
``conf/eval/light_dark.yaml`` (system parameters overridable, e.g. ``initial_var=20``):

    python scripts/light_dark_probe.py [initial_var=20] [slope=2.0]
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from deepksoc import costs, design, evaluation, filters, policies, systems
from deepksoc.pipeline import compose

THRESHOLDS = (0.5, 1.0, 2.0, 4.0)


def probing(system, K, threshold: float):
    target = torch.tensor([system.light, 0.0], dtype=system.dtype)

    def policy(mean, cov):
        lost = torch.diagonal(cov, dim1=-2, dim2=-1).sum(-1) > threshold
        return torch.where(lost[:, None], target - mean, -(mean @ K.T))

    return policy


def main() -> None:
    overrides = {k: float(v) for k, v in (a.split("=", 1) for a in sys.argv[1:])}
    system = systems.build("light_dark", **overrides)
    cfg = compose("evaluate", ["system=light_dark", "eval=light_dark"])
    e, cost = cfg.eval, costs.build(cfg.cost)
    K = design.ce_gain(system, cost).K
    pols = {"ce_lqr": policies.CELQR(K, cost),
            **{f"probe (tr Σ > {t:g})": probing(system, K, t) for t in THRESHOLDS}}
    ev = evaluation.evaluate(system, pols, n_seeds=int(e.n_seeds), horizon=int(e.horizon),
                           seed=int(e.seed), filter=filters.EKF(), cost=cost,
                           **{**evaluation.run_settings(e), "posterior": "none"})
    print(f"light_dark {overrides or ''}: {e.n_seeds} seeds x {e.horizon} steps, eKF\n")
    print("| policy | realised cost, median [95%] | mean | frac_observable (mean) |\n|---|---|---:|---:|")
    for p in pols:
        med, lo, hi = evaluation.median_interval(ev.column(p, "realised_cost"))
        print(f"| {p} | {med:.3g} [{lo:.3g}, {hi:.3g}] | {np.nanmean(ev.column(p, 'realised_cost')):.3g} "
              f"| {np.nanmean(ev.column(p, 'frac_observable')):.3f} |")


if __name__ == "__main__":
    main()
