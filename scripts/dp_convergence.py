"""The belief DP's value as its grid is refined (docs/benchmarks.md): for Åström–Helmersson the
expected loss per step from the prior, V_50(0, b0)/50, on n × n grids; for the one-state sensor
problems the discounted value at the prior belief (x̂, Σ) = (0, 1), on grids of n mean nodes and
n/2 variance nodes. Each row beside the finest: the grid's error.

    python scripts/dp_convergence.py [--nodes 31 61 121] [--problems ah cubic_sensor two_slope_sensor]
"""

from __future__ import annotations

import argparse
import time

import torch

from deepksoc import config, costs, filters, systems
from deepksoc.pipeline import compose
from deepksoc.policies import belief_dp


def _node(option: str, **changes) -> dict:
    node = config.container(compose("evaluate", [f"+policy@policy.dp={option}",
                                                 "eval=astrom_helmersson"]).policy.dp)
    node.pop("_target_")
    return {**node, **changes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, nargs="+", default=[31, 61, 121],
                    help="grid nodes per axis, coarse to fine (default: 31 61 121)")
    ap.add_argument("--problems", nargs="+", default=["ah", "cubic_sensor", "two_slope_sensor"],
                    help="ah (Åström–Helmersson) and one-state systems (default: ah cubic_sensor "
                         "two_slope_sensor)")
    args = ap.parse_args()
    for problem in args.problems:
        if problem == "ah":
            system = systems.build("astrom_helmersson")
            cost = costs.build(compose("evaluate", ["cost=astrom_helmersson"]).cost)
            print("\nÅström–Helmersson, 50 steps: V_50(0, b0)/50 (conf/policy/dp_ah.yaml but the grid)")
            print("| grid | b0 = 0 | b0 = 0.5 | b0 = 1 | b0 = 2 | seconds |")
            print("|---|---:|---:|---:|---:|---:|")
            for n in args.nodes:
                start = time.perf_counter()
                dp = belief_dp.AstromHelmerssonDP(system, cost, **_node(
                    "dp_ah", eta_nodes=n, beta_nodes=n, horizon=50))
                values = [dp.expected_loss(0.0, b) for b in (0.0, 0.5, 1.0, 2.0)]
                print(f"| {n} × {n} | " + " | ".join(f"{v:.4f}" for v in values)
                      + f" | {time.perf_counter() - start:.0f} |")
            continue
        system = systems.build(problem)
        cost = costs.build(compose("evaluate", ["cost=paper"]).cost)
        print(f"\n{problem}: discounted value at (x̂, Σ) = (0, 1), current timing "
              f"(conf/policy/dp_scalar.yaml but the grid)")
        print("| grid (mean × variance) | value | iterations | seconds |")
        print("|---|---:|---:|---:|")
        for n in args.nodes:
            start = time.perf_counter()
            dp = belief_dp.ScalarBeliefDP(system, filters.EKF(timing="current"), cost,
                                          **_node("dp_scalar", mean_nodes=n,
                                                  var_nodes=max(16, n // 2)))
            v = float(dp.grid.interpolate(dp.value, torch.zeros(1, dtype=torch.float64),
                                          torch.zeros(1, dtype=torch.float64)))
            print(f"| {len(dp.grid.a)} × {len(dp.grid.b)} | {v:.4f} | {dp.iterations} | "
                  f"{time.perf_counter() - start:.0f} |")


if __name__ == "__main__":
    main()
