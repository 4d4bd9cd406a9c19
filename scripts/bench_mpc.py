"""The belief MPC's online compute, eager against compiled (``policy.mpc.compile``), on the
paper's example: both in one evaluation on the same seeds (common random numbers), so the
realised costs pair seed by seed; the compilation (the MPC's ``prepare``, before the loop times
the policy) reported apart, and again in a second process (inductor's on-disk cache: only the
trace is paid again).

Target (issue 24): >= 5x less online compute at the same realised cost (paired).

    python scripts/bench_mpc.py [--seeds 20] [--horizon 100] [--no-second]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from deepksoc import evaluation
from deepksoc.pipeline import throughput
from deepksoc.pipeline.problem import Problem


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="seeds (20)")
    ap.add_argument("--horizon", type=int, default=100, help="closed-loop steps (100)")
    ap.add_argument("--no-second", action="store_true",
                    help="skip the second process's preparation (off)")
    args = ap.parse_args()
    problem = Problem.of("paper")
    fast, eager = (problem.policy("mpc", settings={"compile": c}) for c in (True, False))
    start = time.perf_counter()
    ev = problem.evaluate({"mpc_eager": eager, "mpc_compiled": fast}, n_seeds=args.seeds,
                          horizon=args.horizon)
    wall = time.perf_counter() - start
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, paper system, eKF, "
          f"{args.seeds} seeds × {args.horizon} steps, conf/policy/mpc.yaml (horizon "
          f"{fast.horizon}, {fast.iterations} iterations, starts {'+'.join(s.value for s in fast.starts)})\n")
    print("| MPC | online compute per step per trajectory (ms) | mean realised cost |")
    print("|---|---:|---:|")
    compute = {}
    for name in ("mpc_eager", "mpc_compiled"):
        compute[name] = float(np.nanmean(ev.column(name, "online_compute")))
        cost_mean = float(np.nanmean(ev.column(name, "realised_cost")))
        print(f"| {name} | {1e3 * compute[name]:.3g} | {cost_mean:.4g} |")
    print(f"\n× less online compute: {compute['mpc_eager'] / compute['mpc_compiled']:.1f}")
    print(evaluation.report.paired_text(ev, "mpc_compiled", "mpc_eager"))
    d = ev.column("mpc_compiled", "realised_cost") - ev.column("mpc_eager", "realised_cost")
    print(f"largest |difference| of a seed's realised cost: {np.nanmax(np.abs(d)):.3g}")
    print(f"compilation (prepare, this process): {fast.compile_seconds:.1f} s; the evaluation "
          f"in all {wall:.0f} s")
    if not args.no_second:
        seconds = throughput.second_process(f"mpc_prepare_seconds({args.seeds})")
        print(f"a second process's prepare (cache on disk): {seconds:.1f} s")


if __name__ == "__main__":
    main()
