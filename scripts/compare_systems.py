"""Beyond the paper's example: every controller on one system, with the eKF and the UKF.

For each filter: the controllers of :mod:`deepksoc.pipeline.compare` (CE-LQR; SOC-LQR with the
DMD and the deep model of that filter's CE data, w tuned on validation seeds 20000..; policy
search, affine and MLP; full information), evaluated on the evaluation seeds of
``conf/eval/<system>.yaml`` (``default`` where it has none) with a bootstrap particle filter
beside the policy's filter. Prints the tuning, one table (medians with 95% intervals), the
tail of the realised cost, the paired deep − DMD differences and each controller's distance
to the ceiling (the better search policy). Every step's files go to ``--out`` (default
``outputs/compare/<system>``); a rerun reuses the finished ones.

    python scripts/compare_systems.py --system light_dark
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from _common import tuning_arguments

from deepksoc import evaluation, systems
from deepksoc.pipeline import compare


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", required=True, choices=systems.available(),
                    help="the system (required)")
    ap.add_argument("--filters", nargs="+", default=["ekf", "ukf"], help="filters (ekf ukf)")
    ap.add_argument("--seeds", type=int, default=200, help="evaluation seeds (200)")
    ap.add_argument("--particles", type=int, default=None,
                    help="the posterior yardstick's particles (eval.particles, else conf/filter/pf.yaml's)")
    ap.add_argument("--out", type=Path, default=None,
                    help="where its models, searches and evaluations go (outputs/compare/<system>)")
    tuning_arguments(ap)
    args = ap.parse_args()
    settings = {"posterior": "pf"} | ({} if args.particles is None else {"particles": args.particles})
    evaluations, chosen = {}, {}
    for name in args.filters:
        problem = compare.problem_for(args.system, filter=name)
        e, filt = problem.eval, problem.filter
        out = (args.out or Path("outputs/compare") / args.system) / name
        start = time.perf_counter()
        pols, _ = compare.controllers(problem, out, deep_epochs=args.deep_epochs,
                                      n_traj=args.n_traj, val_seeds=args.val_seeds,
                                      weights=args.weights, search_epochs=args.search_epochs,
                                      chosen=chosen)
        made = time.perf_counter() - start
        ev = problem.evaluate(pols, n_seeds=args.seeds, **settings)
        evaluation.write_results(ev, out, title=f"{args.system}, {filt.describe()}")
        evaluations[name] = ev
        print(f"{filt.describe()}: models and searches {made:.0f} s (reused where done), "
              f"evaluated in {time.perf_counter() - start - made:.0f} s", flush=True)

    ceiling = lambda ev: evaluation.report.ceiling_of(  # noqa: E731
        ev, [f"search_{k}" for k in compare.SEARCHES])
    print(f"\n## {args.system}: uncertainty weight w, tuned on validation seeds "
          f"{evaluation.tuning.VALIDATION_SEED}.. ({args.val_seeds} seeds x {e.horizon} steps): "
          f"median realised cost\n")
    print(evaluation.tuning.weight_table(chosen, args.weights))
    print(f"\n## {args.system}: {args.seeds} seeds x {e.horizon} steps (seeds {e.seed}.., true x0 "
          f"{e.x0.value}), particle filter with "
          f"{args.particles or evaluation.posterior_particles(e)} particles; "
          f"{evaluation.MEDIAN_INTERVAL}\n")
    print(evaluation.comparison_table(evaluations))
    print("\n## The tail of the realised cost (what a median hides: the search minimises the mean)\n")
    print(evaluation.report.tail_table(evaluations))
    print("\n## Paired per seed (common random numbers), realised cost\n")
    print(evaluation.report.paired_table(evaluations, lambda ev: [("soc_lqr_deep", "soc_lqr_dmd")] + [
        (p, ceiling(ev)) for p in ev.policies if p not in (ceiling(ev), "full_information")]))
    print("\n## Distance to the ceiling: realised cost over the ceiling's (the search policy with the "
          "lower mean, the search's objective), of the medians and of the means\n")
    print(evaluation.report.ratio_table(evaluations, ceiling, "ceiling"))


if __name__ == "__main__":
    main()
