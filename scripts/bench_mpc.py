"""The belief MPC's online compute, eager against compiled (``policy.mpc.compile``), on the
paper's example or a benchmark problem: both in one evaluation on the same seeds (common random
numbers), so the realised costs pair seed by seed; the compilation (the MPC's ``prepare``,
before the loop times the policy) reported apart with the kernels it compiled, and again in a
second process (inductor's on-disk cache: only the trace is paid again). ``--cold`` compiles
into an empty cache, as a machine's first run does.

Target (issue 24): >= 5x less online compute at the same realised cost (paired).

    python scripts/bench_mpc.py [--seeds 20] [--horizon 100] [--no-second]
    python scripts/bench_mpc.py --problem astrom_helmersson_b05 --filter ukf --seeds 100 --horizon 50 --cold
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default=None,
                    help="a conf/benchmark problem, its mpc controller (default: the paper's system)")
    ap.add_argument("--filter", default="ekf", help="ekf or ukf (ekf)")
    ap.add_argument("--cold", action="store_true",
                    help="compile into an empty inductor cache (a machine's first run) (off)")
    ap.add_argument("--seeds", type=int, default=20, help="seeds (20)")
    ap.add_argument("--horizon", type=int, default=100, help="closed-loop steps (100)")
    ap.add_argument("--no-second", action="store_true",
                    help="skip the second process's preparation (off)")
    args = ap.parse_args()
    if args.cold:  # read when torch's compiler is first imported: before torch
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="bench_mpc_inductor_")
    import numpy as np
    import torch

    from deepksoc import evaluation
    from deepksoc.pipeline import throughput

    problem, option = throughput.mpc_problem(args.problem, args.filter)
    fast, eager = (problem.policy(option, settings={"compile": c}) for c in (True, False))
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    start = time.perf_counter()
    ev = problem.evaluate({"mpc_eager": eager, "mpc_compiled": fast}, n_seeds=args.seeds,
                          horizon=args.horizon)
    wall = time.perf_counter() - start
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"] - graphs
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, "
          f"{args.problem or 'paper system'}, {args.filter}, {args.seeds} seeds × {args.horizon} "
          f"steps, conf/policy/{option}.yaml (horizon "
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
    print(f"compilation (prepare, this process{', an empty cache' if args.cold else ''}): "
          f"{fast.compile_seconds:.1f} s, {graphs} kernels; the evaluation in all {wall:.0f} s")
    if not args.no_second:
        seconds = throughput.second_process(
            f"mpc_prepare_seconds({args.seeds}, problem={args.problem!r}, filter={args.filter!r})")
        print(f"a second process's prepare (cache on disk): {seconds:.1f} s")


if __name__ == "__main__":
    main()
