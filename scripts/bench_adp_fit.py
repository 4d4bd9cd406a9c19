"""The fitting time of the benchmark's fitted values (``adp``, ``adp_grid``): each problem's own
option of each, fitted from nothing in a scratch folder on one thread, as the benchmark fits it
(``Problem.fit_value``), with the mean realised cost of the fit's policy on ``--seeds`` seeds
beside it (the fit is what it was before it got faster).

Target (issue 34): fitting ``adp`` <= 5 min per problem on the 2-core build machine.

    python scripts/bench_adp_fit.py [--problems astrom_helmersson_b00 astrom_helmersson_ab_b05]
                                    [--controllers adp adp_grid] [--seeds 300] [--filter ukf]
                                    [--set rounds=2 explore.seed=51000]

``--set``: settings of the fit's node (dotted keys of ``conf/policy/<option>.yaml``, values read
as YAML), e.g. the rounds and exploration seed of docs/dual-control.md's table.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import yaml

from deepksoc import policies, threads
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
    parser.add_argument("--filter", default="ekf", help="the problems' filter (default ekf)")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                        help="settings of the fit's node, e.g. rounds=2 explore.seed=51000 "
                             "(default: none, the option's own)")
    args = parser.parse_args()
    args.settings = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            parser.error(f"--set: KEY=VALUE, got {item!r}")
        args.settings[key] = yaml.safe_load(value)
    with threads.using(1):  # the benchmark's jobs run torch on one thread each
        _table(args)


def _table(args) -> None:
    said = ", ".join(f"{k}={v}" for k, v in args.settings.items()) or "the option's own"
    print(f"filter {args.filter}; settings: {said}\n")
    print("| problem | controller | option | fit (s) | target | mean realised cost |")
    print("|---|---|---|---:|---|---:|")
    for name in args.problems:
        spec = compose("benchmark", [f"benchmark={name}"]).benchmark
        problem = Problem.from_spec(spec, filter=args.filter)
        for controller in args.controllers:
            option = spec.policies.get(controller)
            if option is None or not problem.fits(option):
                print(f"| {name} | {controller} | – | – | – | not a fitted controller here |")
                continue
            with tempfile.TemporaryDirectory() as work:
                start = time.perf_counter()
                value = problem.fit_value(option, Path(work) / controller, args.settings)
                seconds = time.perf_counter() - start
                policy = policies.load(value, system=problem.system)
                policy.name = controller
                cost = "–"
                if args.seeds:
                    ev = problem.evaluate({controller: policy}, n_seeds=args.seeds)
                    cost = f"{float(ev.column(controller, 'realised_cost').mean()):.4g}"
            met = "met" if seconds <= TARGET_S else "not met"
            print(f"| {name} | {controller} | {option} | {seconds:.0f} | ≤ {TARGET_S:.0f}: {met} "
                  f"| {cost} |", flush=True)


if __name__ == "__main__":
    main()
