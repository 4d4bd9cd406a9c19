"""Which filter: the paper's controllers with the eKF and with the UKF, against a particle filter.

For each filter of ``--filters`` this takes the models ``make demo`` made from that filter's CE
data and evaluated (DMD and deep, each with its gain beside it, as listed in
``<demo-dir>/<filter>/models.json``), tunes each lifted model's uncertainty weight w on
validation seeds 20000.. (the median realised cost over ``--val-seeds`` seeds, grid ``--weights``),
and evaluates CE-LQR, SOC-LQR (DMD), SOC-LQR (deep) and full information with that filter in the
loop and a bootstrap particle filter beside it (``eval.posterior=pf``) on the evaluation seeds
of ``conf/eval/default.yaml``. It then compares the deep and DMD models' multi-step prediction on
held-out CE trajectories of each filter's recipe.

    make demo && python scripts/compare_filters.py [--seeds 200] [--horizon 1000]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from _common import tuning_arguments

from deepksoc import data as datasets
from deepksoc import evaluation, policies
from deepksoc.models.prediction import error_rows, error_table
from deepksoc.pipeline.problem import Problem


def lifted_models(system, filt, demo_dir: Path) -> dict:
    """The DMD model and deep checkpoint the demo evaluated with filter ``filt`` (SOC-LQR
    policies, from its ``models.json``)."""
    listing = demo_dir / filt.name / "models.json"
    if not listing.is_file():
        raise SystemExit(f"{listing}: missing; run make demo (with demo.deep_epochs > 0) first")
    paths = json.loads(listing.read_text())
    if set(paths) != {"soc_lqr_dmd", "soc_lqr_deep"}:
        raise SystemExit(f"{listing}: lists {sorted(paths)}; the comparison needs the DMD and the "
                         f"deep model (run make demo with demo.deep_epochs > 0)")
    return {k.removeprefix("soc_lqr_"): policies.load(p, system=system) for k, p in paths.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--filters", nargs="+", default=["ekf", "ukf"], help="filters (ekf ukf)")
    ap.add_argument("--seeds", type=int, default=200, help="evaluation seeds (200)")
    ap.add_argument("--horizon", type=int, default=1000, help="closed-loop steps (1000)")
    ap.add_argument("--particles", type=int, default=None,
                    help="the posterior yardstick's particles (eval.particles, else conf/filter/pf.yaml's)")
    ap.add_argument("--demo-dir", type=Path, default=Path("outputs/demo"),
                    help="where make demo wrote its models (outputs/demo)")
    tuning_arguments(ap)
    args = ap.parse_args()
    changes = {"posterior": "pf"} | ({} if args.particles is None else {"particles": args.particles})
    evaluations, chosen = {}, {}
    for name in args.filters:
        problem = Problem.of("paper", filter=name)  # the demo's models' problem
        system, filt, e = problem.system, problem.filter, problem.eval
        models = {kind: p.model for kind, p in lifted_models(system, filt, args.demo_dir).items()}
        pols = {"ce_lqr": problem.policy("ce_lqr"),
                **problem.tuned_soc_lqr(models, n_seeds=args.val_seeds, grid=args.weights,
                                        chosen=chosen, horizon=args.horizon),
                "full_information": problem.policy("full_information")}
        start = time.perf_counter()
        evaluations[name] = problem.evaluate(pols, n_seeds=args.seeds, horizon=args.horizon,
                                             **changes)
        print(f"{filt.describe()}: evaluated in {time.perf_counter() - start:.0f} s",
              flush=True)
    print(f"\n## Uncertainty weight w, tuned on validation seeds {evaluation.tuning.VALIDATION_SEED}.. "
          f"({args.val_seeds} seeds x {args.horizon} steps): median realised cost\n")
    print(evaluation.tuning.weight_table(chosen, args.weights))
    print(f"\n## Which filter: {args.seeds} seeds x {args.horizon} steps (seeds {e.seed}..), "
          f"particle filter with {args.particles or evaluation.posterior_particles(e)} "
          f"particles; {evaluation.MEDIAN_INTERVAL}\n")
    print(evaluation.comparison_table(evaluations))
    print("\n## Deep vs DMD multi-step prediction on held-out CE data of each filter "
          "(normalised RMS error, 500 trajectories x 60 steps, seed + 1)\n")
    rows = {}
    for name in args.filters:
        filt = Problem.of("paper", filter=name).filter
        lifted = lifted_models(system, filt, args.demo_dir)
        dmd, deep = lifted["dmd"].model, lifted["deep"].model
        held = datasets.regenerate(datasets.load(dmd.meta["dataset"]).meta, system, n_traj=500,
                                   horizon=60)
        rows[filt.label] = error_rows(dmd, deep, held.eta, held.u, deep.eta_std)
    print(error_table(rows, key="filter"))

if __name__ == "__main__":
    main()
