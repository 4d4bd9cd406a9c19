"""The fitting time of the benchmark's fitted values (``adp``, ``adp_grid``): each problem's own
option of each, fitted from nothing in a scratch folder on one thread, as the benchmark fits it
(``Problem.fit_value``), with the mean realised cost of the fit's policy on ``--seeds`` seeds
beside it (the fit is what it was before it got faster).

Target (issue 34): fitting ``adp`` <= 5 min per problem on the 2-core build machine.

    python scripts/bench_adp_fit.py [--problems astrom_helmersson_b00 astrom_helmersson_ab_b05]
                                    [--controllers adp adp_grid] [--seeds 300]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from deepksoc import threads
from deepksoc.pipeline import compose
from deepksoc.pipeline.problem import Problem

TARGET_S = 300.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problems", nargs="+", default=["astrom_helmersson_b00"],
                        help="benchmark problems (conf/benchmark/; default astrom_helmersson_b00)")
    parser.add_argument("--controllers", nargs="+", default=["adp_grid"],
                        help="the problem's fitted controllers to time (default adp_grid)")
    parser.add_argument("--seeds", type=int, default=300,
                        help="evaluation seeds of each fit's policy (default 300; 0: none)")
    args = parser.parse_args()
    with threads.using(1):  # the benchmark's jobs run torch on one thread each
        _table(args)


def _table(args) -> None:
    print("| problem | controller | option | fit (s) | target | mean realised cost |")
    print("|---|---|---|---:|---|---:|")
    for name in args.problems:
        spec = compose("benchmark", [f"benchmark={name}"]).benchmark
        problem = Problem.from_spec(spec)
        for controller in args.controllers:
            option = spec.policies.get(controller)
            if option is None or not problem.fits(option):
                print(f"| {name} | {controller} | – | – | – | not a fitted controller here |")
                continue
            with tempfile.TemporaryDirectory() as work:
                start = time.perf_counter()
                problem.fit_value(option, Path(work) / controller)
                seconds = time.perf_counter() - start
                policy = problem.fitted_policy(option, Path(work) / controller, controller)
                cost = "–"
                if args.seeds:
                    ev = problem.evaluate({controller: policy}, n_seeds=args.seeds)
                    cost = f"{float(ev.column(controller, 'realised_cost').mean()):.4g}"
            met = "met" if seconds <= TARGET_S else "not met"
            print(f"| {name} | {controller} | {option} | {seconds:.0f} | ≤ {TARGET_S:.0f}: {met} "
                  f"| {cost} |", flush=True)


if __name__ == "__main__":
    main()
