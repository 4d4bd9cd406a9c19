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
import subprocess
import sys
import time

import numpy as np
import torch

from deepksoc import costs, evaluation, filters, policies, systems
from deepksoc.pipeline import compare


def build(compile: bool):
    cfg = compare.evaluate_config("paper", f"policy.mpc.compile={str(compile).lower()}")
    system, cost = systems.build(cfg.system), costs.build(cfg.cost)
    filt = filters.build(cfg.filter, system)
    mpc = policies.build(cfg.policy.mpc, system=system, filter=filt, cost=cost, name="mpc")
    return cfg, system, filt, cost, mpc


def second_process(seeds: int) -> float:
    """Seconds a fresh process takes to prepare the compiled MPC for ``seeds`` trajectories."""
    code = ("import sys, time; sys.argv = ['x']; from bench_mpc import *; "
            f"cfg, system, filt, cost, mpc = build(True); B = {seeds}; "
            "mpc.prepare(system.initial_mean.expand(B, -1), system.initial_cov.expand(B, -1, -1)); "
            "print(mpc.compile_seconds)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=sys.path[0])
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="seeds (20)")
    ap.add_argument("--horizon", type=int, default=100, help="closed-loop steps (100)")
    ap.add_argument("--no-second", action="store_true",
                    help="skip the second process's preparation (off)")
    args = ap.parse_args()
    cfg, system, filt, cost, fast = build(True)
    _, _, _, _, eager = build(False)
    e = cfg.eval
    settings = dict(evaluation.run_settings(e), cost=cost, filter=filt, progress=False)
    start = time.perf_counter()
    ev = evaluation.evaluate(system, {"mpc_eager": eager, "mpc_compiled": fast}, n_seeds=args.seeds,
                           horizon=args.horizon, seed=int(e.seed), **settings)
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
        print(f"a second process's prepare (cache on disk): {second_process(args.seeds):.1f} s")


if __name__ == "__main__":
    main()
