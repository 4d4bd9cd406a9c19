"""The read-outs compared: fixed gains against gains scheduled on the belief (issue 22's numbers).

For each system and filter (its problem of the system's own options, ``Problem.of``): the CE
data of its data recipe; a linear DMD model (Ψ = [η; 1], its LQR gain) and a bilinear one under
every read-out (``design.readout=lqr|sdre|ilqr|finite_horizon``, the last with the evaluation's
horizon); with ``--deep-epochs`` the deep models (linear: LQR; bilinear: lqr, sdre, ilqr); with
``--search-epochs`` the policy searches; beside CE-LQR, ``ce_sdre`` and the full-information
floor, on ``--seeds`` seeds of the problem's evaluation. Prints, per policy, the mean, median and
max realised cost, the fraction diverged, of steps on the fallback gain, the online compute and
the paired difference against ``--against``; then each lifted policy's design check (its gain
file's); ``--mpc-seeds`` runs the belief MPC beside the scheduled read-outs. Every model and
evaluation is kept under ``--out`` (cached: a rerun reuses what is done).

    python scripts/compare_readouts.py [--systems unknown_gain paper] [--filters ekf ukf]
        [--seeds 1000] [--horizon 200] [--out outputs/readouts] [--deep-epochs 5]
        [--search-epochs 12] [--mpc-seeds 100]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from deepksoc import config, evaluation, models, policies
from deepksoc.pipeline import compare, steps
from deepksoc.pipeline.problem import Problem, cached_evaluation, evaluation_key

BESIDE_MPC = ("ce_sdre", "soc_bilinear_sdre", "soc_bilinear_ilqr")


def check_rows(made: dict) -> list[str]:
    """Every lifted policy's design check, as its gain file records it (deepksoc.design_check)."""
    out = ["| policy | predicted | CE rollout | stationary gain's CE rollout | gap | flagged |",
           "|---|---:|---:|---:|---:|---|"]
    for name, (_, gain) in made.items():
        if gain is not None:
            c = models.load_gain(gain)["report"]["ce_check"]
            base = f"{c['baseline']:.4g}" if "baseline" in c else "–"
            out.append(f"| {name} | {c['predicted']:.4g} | {c['rollout']:.4g} | {base} | "
                       f"{c['gap']:+.3g} | {'yes' if c['flagged'] else 'no'} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", nargs="+", default=["unknown_gain"], help="(unknown_gain)")
    ap.add_argument("--filters", nargs="+", default=["ekf", "ukf"], help="(ekf ukf)")
    ap.add_argument("--seeds", type=int, default=1000, help="evaluation seeds (1000)")
    ap.add_argument("--horizon", type=int, default=None, help="(the problem's evaluation's)")
    ap.add_argument("--against", default="ce_sdre", help="the paired differences' reference (ce_sdre)")
    ap.add_argument("--out", type=Path, default=Path("outputs/readouts"),
                    help="models and evaluations (outputs/readouts)")
    ap.add_argument("--deep-epochs", type=int, default=0, help="deep models' epochs (0: none)")
    ap.add_argument("--search-epochs", type=int, default=0, help="searches' epochs (0: none)")
    ap.add_argument("--mpc-seeds", type=int, default=0, help="the belief MPC's seeds (0: none)")
    args = ap.parse_args()
    for name in args.systems:
        for filt_name in args.filters:
            problem, here = Problem.of(name, filter=filt_name), args.out / name / filt_name
            horizon, start = args.horizon or problem.horizon, time.perf_counter()
            builtin = ("ce_lqr", "ce_sdre", "full_information")
            pols = {p: problem.policy(p) for p in builtin}
            nodes = {p: config.container(problem.policy_node(p)) for p in builtin}
            made = compare.readout_models(problem, here, deep_epochs=args.deep_epochs,
                                          search_epochs=args.search_epochs)
            pols.update({p: policies.load(model, gain) for p, (model, gain) in made.items()})
            files = [f for pair in made.values() for f in pair]
            ev = cached_evaluation(here / "readouts.json", evaluation_key(
                problem, "readouts", [nodes, list(pols)], n_seeds=args.seeds, horizon=horizon,
                files=files), lambda: problem.evaluate(pols, n_seeds=args.seeds, horizon=horizon,
                                                       progress=steps.on_terminal()))
            print(f"\n{name}, {problem.filter.describe()}, {args.seeds} seeds × {horizon} steps "
                  f"({time.perf_counter() - start:.0f} s, reused where done); paired: policy − "
                  f"{args.against}, mean [95% bootstrap interval] over seeds where both finite")
            against = args.against if args.against in pols else None
            print(evaluation.report.tail_and_paired_table(ev, pols, against))
            check = problem.config("design").design.check
            print(f"\ndesign checks ({problem.system.name}, {problem.filter.describe()}: "
                  f"{check.beliefs} beliefs of the CE data × {check.horizon} steps; flagged: CE "
                  f"rollout dearer than predicted, or than the stationary gain's, by more than "
                  f"{check.max_gap})")
            print("\n".join(check_rows(made)))
            if args.mpc_seeds:
                beside = {p: pols[p] for p in BESIDE_MPC if p in pols} | {"mpc": problem.policy("mpc")}
                mpc_ev = cached_evaluation(here / "mpc.json", evaluation_key(
                    problem, "readouts+mpc", [nodes, list(beside),
                                              config.container(problem.policy_node("mpc"))],
                    n_seeds=args.mpc_seeds,
                    horizon=horizon, files=files), lambda: problem.evaluate(
                        beside, n_seeds=args.mpc_seeds, horizon=horizon,
                        progress=steps.on_terminal()))
                print(f"\nthe MPC's seeds ({args.mpc_seeds} × {horizon}; conf/policy/mpc.yaml); "
                      f"paired: policy − mpc")
                print(evaluation.report.tail_and_paired_table(mpc_ev, beside, "mpc"))


if __name__ == "__main__":
    main()
