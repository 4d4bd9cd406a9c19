"""Deep Koopman vs DMD: multi-step η prediction and closed loop, on the dataset's own system.

    python scripts/compare_models.py --ckpt outputs/train/RUN/checkpoints/best.ckpt \\
        --data data/paper_many_N2000_T100_seed0.npz [--seeds 200] [--tune]

* DMD (``conf/model/dmd.yaml``: Ψ = [η; 1]) is fitted to the same training dataset as the deep model.
* Prediction: ``--heldout`` fresh CE trajectories of the dataset's recipe, seed + 1
  (``deepksoc.data.regenerate``), η rolled from η_0 with the lifted A, B only; RMS error of η
  normalised by the training std over steps 1..H, for H = 10, 30, 50; then the same starts with
  the inputs scaled, and the states a SOC-LQR (DMD) closed loop visits.
* Closed loop (``conf/eval/default.yaml``): CE-LQR, SOC-LQR (DMD), SOC-LQR (deep), full
  information; medians with 95% order-statistic intervals and the paired per-seed difference
  deep − DMD.
* --tune: each model's uncertainty weight w chosen from ``--weights`` by median realised cost on
  validation seeds 20000.. (``deepksoc.evaluation.tune_weight``), then both evaluated again.
"""

from __future__ import annotations

import argparse

import torch
from _common import tuning_arguments

from deepksoc import config, evaluation, models, policies, simulate, systems
from deepksoc import data as datasets
from deepksoc.models.prediction import error_rows, error_table
from deepksoc.pipeline.problem import Problem

METRICS = ["realised_cost", "wide_sense_cost", "design_objective", "estimation_error",
           "frac_observable"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", required=True, help="the deep model's checkpoint (required)")
    ap.add_argument("--data", required=True, help="the dataset it was trained on (required)")
    ap.add_argument("--seeds", type=int, default=200, help="evaluation seeds (200)")
    ap.add_argument("--horizon", type=int, default=1000, help="closed-loop steps (1000)")
    ap.add_argument("--heldout", type=int, default=2000, help="held-out CE trajectories (2000)")
    ap.add_argument("--tune", action="store_true", help="tune w for each model (off)")
    ap.add_argument("--prediction-only", action="store_true",
                    help="stop after the prediction tables, a quick screen of a run (off)")
    tuning_arguments(ap, models=False)
    args = ap.parse_args()
    ds = datasets.load(args.data)
    system = systems.build(ds.meta["system"]["name"])
    systems.check_recorded(ds.meta["system"], system, f"dataset {args.data}", allow=False)
    dmd, deep = config.build("model/dmd")(ds.eta, ds.u), models.load_deep(args.ckpt)
    std = deep.eta_std
    print(f"training data {args.data}: {ds.n_traj} x {ds.horizon}, system {system.name}\n")
    print(f"## Multi-step η prediction, {args.heldout} held-out CE trajectories of the dataset's "
          "recipe, the inputs scaled (0: autonomous CE dynamics; normalised RMS)\n")
    rows = {}
    for scale in (1.0, 0.0, 0.5):
        r = datasets.regenerate(ds.meta, system, n_traj=args.heldout, horizon=60, input_scale=scale)
        rows[f"× {scale:g}"] = error_rows(dmd, deep, r.eta, r.u, std)
    print(error_table(rows, key="inputs"))
    if args.prediction_only:
        return
    problem = Problem.of(system.name, filter=ds.filter.name, timing=ds.filter.timing,
                         cost="paper", eval="default")
    cost = problem.cost
    soc_dmd = policies.soc_lqr(dmd, cost)
    visited = simulate.ClosedLoopStates(policy=soc_dmd, first=100, every=100, starts=3,
                                        allow_system_mismatch=False)(
        system, n_traj=300, horizon=50, input_signal=simulate.GaussianInput(std=0.0, mean=0.0),
        initial_mean=simulate.GaussianMean(std=0.0, mean=0.0),
        initial_cov=simulate.ScaledPriorCov(low=1.0, high=1.0),
        generator=torch.Generator().manual_seed(30), filter=ds.filter, compile="auto")
    print("\n## The same, from the states the closed loop visits\n")
    print("(η at steps 100, 200, 300 of 100 SOC-LQR (DMD) closed loops from x0 = 0, continued in")
    print("CE mode under the same policy: deepksoc.simulate.ClosedLoopStates, seed 30)\n")
    print(error_table({"visited": error_rows(dmd, deep, visited.eta, visited.u, std)}, key="states"))
    base = {p: problem.policy(p) for p in ("ce_lqr", "full_information")}
    run = dict(n_seeds=args.seeds, horizon=args.horizon)
    w0 = cost.uncertainty_weight
    print(f"\n## Closed loop, cost=paper (w = {w0:g}), {args.seeds} seeds x {args.horizon} steps\n")
    ev = problem.evaluate({**base, "soc_lqr_dmd": soc_dmd,
                           "soc_lqr_deep": policies.soc_lqr(deep, cost)}, **run)
    print(evaluation.summary_table(ev, METRICS) + "\n\n"
          + evaluation.paired_text(ev, "soc_lqr_deep", "soc_lqr_dmd"))
    if not args.tune:
        return
    print(f"\n## Tuning w on validation seeds 20000.. ({args.val_seeds} seeds): median realised cost\n")
    chosen = {}
    tuned = problem.tuned_soc_lqr({"dmd_tuned": dmd, "deep_tuned": deep}, n_seeds=args.val_seeds,
                                  grid=args.weights, chosen=chosen, horizon=args.horizon)
    print(evaluation.tuning.weight_table(chosen, args.weights) + "\n")
    ev = problem.evaluate({**base, **tuned}, **run)
    print(evaluation.summary_table(ev, METRICS) + "\n\n"
          + evaluation.paired_text(ev, "soc_lqr_deep_tuned", "soc_lqr_dmd_tuned"))


if __name__ == "__main__":
    main()
