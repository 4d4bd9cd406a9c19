"""Closed-loop evaluation speed: S seeds x N steps of the paper system, one batch per policy.

Target: 1000 seeds x 1000 steps in <= 30 s on a 2-core CPU for CE-LQR, SOC-LQR (DMD)
and the full-information floor together.

    python scripts/bench_evaluate.py [--seeds 1000] [--horizon 1000]
"""

from __future__ import annotations

import argparse
import time

import torch

from deepksoc import config, data, evaluate, filters, policies, simulate, systems
from deepksoc.pipeline import compose, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1000, help="seeds (1000)")
    ap.add_argument("--horizon", type=int, default=1000, help="closed-loop steps (1000)")
    args = ap.parse_args()
    system, ekf = systems.make("paper"), filters.EKF()
    r = data.generate(system, compose("simulate", ["data=paper"]).data, filter=ekf)
    model = config.build("model/dmd")(r.eta, r.u)
    cfg = compose("evaluate")
    e, cost = cfg.eval, steps.build_cost(cfg.cost)
    settings = dict(evaluate.run_settings(e), seed=int(e.seed), filter=ekf, cost=cost)
    pols = policies.evaluation_policies(cfg.policy, ["ce_lqr", "full_information"], {},
                                        system=system, filter=ekf, cost=cost,
                                        allow_system_mismatch=False, redesign=False)
    pols = {"ce_lqr": pols["ce_lqr"], "soc_lqr": policies.soc_lqr(model, cost),
            "full_information": pols["full_information"]}
    for fuse in (False, True):  # warm-up (compilation of both kernels)
        evaluate.evaluate(system, pols, n_seeds=4, horizon=5, fuse=fuse, **settings)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}\n")
    print("| what | seeds x steps | seconds | seed-steps/s |")
    print("|---|---:|---:|---:|")
    start = time.perf_counter()
    noise = simulate.seed_noise(system, range(args.seeds), args.horizon, truncation=e.truncation,
                                x0=e.x0)
    t_noise = time.perf_counter() - start
    print(f"| noise draw (per-seed generators) | {args.seeds} x {args.horizon} | {t_noise:.2f} | "
          f"{args.seeds * args.horizon / t_noise:.3g} |")
    for name, policy in pols.items():
        for fuse, how in ((False, "policy in Python (baseline)"), (True, "policy fused")):
            start = time.perf_counter()
            run = simulate.closed_loop(system, policy, noise, fuse=fuse)
            evaluate.run_metrics(system, run, cost, policy.objective)
            dt = time.perf_counter() - start
            print(f"| closed loop + metrics: {name}, {how} | {args.seeds} x {args.horizon} | "
                  f"{dt:.2f} | {args.seeds * args.horizon / dt:.3g} |")
    for fuse, how in ((False, "policies in Python (baseline)"), (True, "policies fused")):
        start = time.perf_counter()
        ev = evaluate.evaluate(system, pols, n_seeds=args.seeds, horizon=args.horizon,
                               fuse=fuse, **settings)
        t_all = time.perf_counter() - start
        evaluate.summary_table(ev)
        print(f"| evaluate(): all three policies, end to end, {how} | {args.seeds} x "
              f"{args.horizon} | {t_all:.2f} | {3 * args.seeds * args.horizon / t_all:.3g} |")
    print(f"\ntarget <= 30 s for the three policies: {'met' if t_all <= 30 else 'NOT met'} "
          f"({t_all:.1f} s)")


if __name__ == "__main__":
    main()
