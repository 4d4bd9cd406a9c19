"""Table 1 of the paper, in both cost configurations, over several training draws.

For each training draw d (dataset seed d): the authors' data (one CE trajectory of
10,000 steps, u ~ N(0, 0.2²), x0 = randn(3), Σ0 = diag(rand(3))), linear DMD with
Ψ = [η; 1], then LQR designs with the ``reference`` weight (identity on vech L: the
authors' code) and the ``paper`` weight (Q** on [x, vech L], §III-D). Every
controller runs on the same evaluation seeds (true state starting at 0, real eKF).

    python scripts/reproduce_paper.py [--draws 10] [--seeds 200] [--horizon 1000]

Prints, per draw, the medians over evaluation seeds, then the median over the
draws that gave a working controller (design succeeded and no seed diverged).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from deepksoc import config, costs, policies
from deepksoc import data as datasets
from deepksoc.errors import DesignError
from deepksoc.pipeline.problem import Problem

METRICS = ["realised_cost", "reference_cost", "estimation_error_per_entry", "frac_observable"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=10, help="training draws (10)")
    ap.add_argument("--seeds", type=int, default=200, help="evaluation seeds (200)")
    ap.add_argument("--horizon", type=int, default=1000, help="closed-loop steps (1000)")
    ap.add_argument("--eval-seed", type=int, default=None, help="first evaluation seed (eval.seed)")
    args = ap.parse_args()
    problem = Problem.of("paper")  # the authors' data (data=paper), the paper's cost and eval
    ce, full = problem.policy("ce_lqr"), problem.policy("full_information")
    seed = int(problem.eval.seed) if args.eval_seed is None else args.eval_seed
    weighted = {w: costs.build(w) for w in ("reference", "paper")}
    per_draw: dict[str, list[dict]] = {}
    working = {"reference": 0, "paper": 0}
    tmp = Path(tempfile.mkdtemp(prefix="deepksoc-repro-"))
    print(f"{args.draws} training draws; {args.seeds} evaluation seeds x {args.horizon} steps; "
          f"true x0 = 0\n")
    print("| draw | policy | " + " | ".join(METRICS) + " | diverged |")
    print("|---" * (len(METRICS) + 3) + "|")
    for d in range(args.draws):
        ds = datasets.load(problem.dataset(tmp / f"d{d}.npz", {"data.seed": d}))
        model = config.build("model/dmd")(ds.eta, ds.u)
        pols = {"ce_lqr": ce, "full_information": full}
        for weighting, cost in weighted.items():
            try:
                pols[f"soc_lqr_{weighting}"] = policies.soc_lqr(model, cost)
            except DesignError as exc:
                print(f"| {d} | soc_lqr_{weighting} | design refused: {exc} |")
        ev = problem.evaluate(pols, n_seeds=args.seeds, horizon=args.horizon, seed=seed)
        for name in pols:
            row = {m: float(np.nanmedian(ev.column(name, m))) for m in METRICS}
            row["diverged"] = len(ev.diverged[name])
            per_draw.setdefault(name, []).append(row)
            if name.startswith("soc_lqr_") and row["diverged"] == 0:
                working[name.removeprefix("soc_lqr_")] += 1
            cells = " | ".join(f"{row[m]:.3g}" for m in METRICS)
            print(f"| {d} | {name} | {cells} | {row['diverged']}/{args.seeds} |", flush=True)
    print(f"\nworking SOC-LQR controllers: reference {working['reference']}/{args.draws}, "
          f"paper {working['paper']}/{args.draws}\n")
    print("Median over working draws of the per-draw medians (min-max over draws):\n")
    print("| policy | " + " | ".join(METRICS) + " |")
    print("|---" * (len(METRICS) + 1) + "|")
    for name, rows in per_draw.items():
        ok = [r for r in rows if r["diverged"] == 0]
        cells = []
        for m in METRICS:
            v = np.array([r[m] for r in ok])
            cells.append(f"{np.median(v):.3g} ({v.min():.3g}–{v.max():.3g})" if v.size else "–")
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
