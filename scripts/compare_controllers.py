"""Controllers compared: every system × controller × filter in one table, and cost against compute.

For each system and filter: the controllers of :mod:`deepksoc.pipeline.compare` (models and
searches under ``--models``; ``--models outputs/compare`` shares compare_systems.py's) on
``--seeds`` seeds, the particle filter beside the policy's filter; and the belief-space MPC
(``conf/policy/mpc.yaml``, overrides from ``--mpc``) with CE-LQR and SOC-LQR (DMD) beside it on
``--mpc-seeds`` × ``--mpc-steps`` (seconds per step: fewer of both), for the paired differences.
Online compute: each policy's wall time per step per trajectory on this machine. Prints the
tables and plots realised cost against compute (``--plot``); each evaluation is kept under
``--out``, and a rerun reuses the finished ones.

    python scripts/compare_controllers.py [--systems paper light_dark unknown_gain] [--seeds 200]
        [--mpc-seeds 20] [--mpc-steps 200] [--mpc policy.mpc.horizon=10 ...]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import yaml
from _common import tuning_arguments

from deepksoc import config, evaluation, systems
from deepksoc.pipeline import compare, steps
from deepksoc.pipeline.problem import cached_evaluation, evaluation_key

SYSTEMS = ("paper", "light_dark", "unknown_gain")
COLUMNS = ("realised_cost", "wide_sense_cost", "estimation_error", "posterior_error",
           "frac_observable", "online_compute")
BESIDE_MPC = ("ce_lqr", "soc_lqr_dmd")  # run beside the MPC on its seeds, for the paired table


def _mpc_settings(texts) -> dict:
    """``--mpc policy.mpc.KEY=VALUE ...`` as {KEY: VALUE} (the values read as YAML)."""
    return {k.removeprefix("policy.mpc."): yaml.safe_load(v)
            for k, v in (t.split("=", 1) for t in texts)}


def run_system(name: str, args) -> dict:
    """{filter: (full evaluation, MPC evaluation)} for system ``name``."""
    out = {}
    changes = {"posterior": "pf"} | ({} if args.particles is None else {"particles": args.particles})
    for filt_name in args.filters:
        problem, here = compare.problem_for(name, filter=filt_name), args.out / name / filt_name
        start = time.perf_counter()
        models = (args.models or args.out / "models") / name / filt_name
        pols, files = compare.controllers(problem, models, deep_epochs=args.deep_epochs,
                                          n_traj=args.n_traj, val_seeds=args.val_seeds,
                                          weights=args.weights, search_epochs=args.search_epochs,
                                          chosen={})
        made = {"controllers": list(pols), "tuning": [args.val_seeds, args.weights], **changes}
        full = cached_evaluation(here / "controllers.json", evaluation_key(
            problem, "controllers", made, n_seeds=args.seeds, horizon=problem.horizon,
            files=files), lambda: problem.evaluate(pols, n_seeds=args.seeds, **changes))
        mpc_settings = _mpc_settings(args.mpc)
        beside = {**{k: pols[k] for k in BESIDE_MPC},
                  "mpc": problem.policy("mpc", settings=mpc_settings)}
        horizon = min(args.mpc_steps, problem.horizon)
        mpc_run = cached_evaluation(here / "mpc.json", evaluation_key(
            problem, "mpc", {**made, "mpc": config.container(problem.policy_node(
                "mpc", mpc_settings))}, n_seeds=args.mpc_seeds, horizon=horizon, files=files),
            lambda: problem.evaluate(beside, n_seeds=args.mpc_seeds, horizon=horizon,
                                     progress=steps.on_terminal(), **changes))
        print(f"{name}, {problem.filter.describe()}: {time.perf_counter() - start:.0f} s "
              f"(reused where done)", flush=True)
        out[filt_name] = (full, mpc_run)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=systems.available(),
                    help=f"systems ({' '.join(SYSTEMS)})")
    ap.add_argument("--filters", nargs="+", default=["ekf", "ukf"], help="filters (ekf ukf)")
    ap.add_argument("--seeds", type=int, default=200, help="evaluation seeds (200)")
    ap.add_argument("--mpc-seeds", type=int, default=20, help="the MPC's seeds (20)")
    ap.add_argument("--mpc-steps", type=int, default=200,
                    help="MPC closed-loop steps, at most the system's evaluation horizon (200)")
    ap.add_argument("--mpc", nargs="*", default=[], metavar="KEY=VALUE",
                    help="the MPC's settings (conf/policy/mpc.yaml), e.g. policy.mpc.horizon=10 (none)")
    ap.add_argument("--particles", type=int, default=None,
                    help="the posterior yardstick's particles (eval.particles, else conf/filter/pf.yaml's)")
    ap.add_argument("--out", type=Path, default=Path("outputs/controllers"),
                    help="where the evaluations are kept (outputs/controllers)")
    ap.add_argument("--models", type=Path, default=None,
                    help="where the models and searches are made or reused (<--out>/models)")
    ap.add_argument("--plot", type=Path, default=None,
                    help="the plot of cost against compute (<--out>/controllers.png)")
    tuning_arguments(ap)
    args = ap.parse_args()
    args.plot = args.plot or args.out / "controllers.png"
    results = {name: run_system(name, args) for name in args.systems}
    first = compare.problem_for(args.systems[0])
    rows = []  # (system, evaluation, policy, label, from the MPC's run)
    for name, per in results.items():
        for full, mpc in per.values():
            rows += [(name, full, p, p, False) for p in full.policies]
            rows += [(name, mpc, p, f"{p} (MPC's seeds)", True) for p in BESIDE_MPC]
            rows.append((name, mpc, "mpc", "mpc", True))
    node = first.policy_node("mpc", _mpc_settings(args.mpc))
    print(f"\n## Controllers compared (MPC: horizon {node.horizon}, {node.iterations} iterations, "
          f"terminal {node.terminal}, w {first.cost.uncertainty_weight}); "
          f"{evaluation.MEDIAN_INTERVAL}; online compute in seconds per step per trajectory\n")
    print(evaluation.report.controllers_table([r[:4] for r in rows], COLUMNS))
    print("\n## Paired per seed on the MPC's seeds (common random numbers)\n")
    print(evaluation.report.against_table([(name, mpc) for name, per in results.items()
                                         for _, mpc in per.values()], "mpc", BESIDE_MPC))
    evaluation.report.cost_against_compute(rows, args.plot)
    print(f"\nplot: {args.plot}")


if __name__ == "__main__":
    main()
