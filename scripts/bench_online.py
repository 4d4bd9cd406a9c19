"""Online compute of the value-of-information controllers: the seconds one call takes per
trajectory with ``--batch`` beliefs batched, the beliefs a CE closed loop visits half-way through
the run (its first ``--batch`` seeds), beside the CE controller and one filter step of the same
batch timed in the same run (the ratios are what another machine reproduces).

The controllers are made here as the benchmark makes them, each from the problem's own option
(``benchmark.policies``: the unknown gain's ``belief_ilqg`` is DDP), ``adp`` smaller: the DMD fitted on
the problem's CE data (the comparisons' fit, with the well-posing ridge; the lookahead values
by its SOC design's Riccati value), ``adp`` fitted
on 20 exploring runs a scale, one round (its online cost is the lookahead's on the same
features whatever the fit) — so are the problem's other fitted controllers (``adp_grid``,
``adp_standardised``), each against ``adp``'s target.

Targets (issue 34): lookahead d = 1 and ``adp`` <= 1e-4 s, ``belief_ilqg`` <= 1e-3 s per step
per trajectory at 1000 batched.

    python scripts/bench_online.py [--problem astrom_helmersson_b05] [--batch 1000]
                                   [--controllers adp lookahead_lifted belief_ilqg]
                                   [--repeats 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from deepksoc import models, policies, threads
from deepksoc.filters import Gaussian
from deepksoc.pipeline import compose, method
from deepksoc.pipeline.problem import Problem
from deepksoc.policies.adp import visited

TARGETS = {"adp": 1e-4, "lookahead_lifted": 1e-4, "belief_ilqg": 1e-3}
TARGET_OF_FITTED = TARGETS["adp"]  # every fitted value's lookahead (adp_grid, adp_standardised)


def controller(problem: Problem, spec, name: str, work: Path):
    """The controller ``name`` made for ``problem`` (of the benchmark node ``spec``) in
    ``work``."""
    if fitted(problem, spec, name):  # adp, adp_grid, adp_standardised: a small fit
        value = problem.fit_value(option(spec, name), work / name, {"explore.runs": 20, "rounds": 1})
        return policies.load(value, system=problem.system)
    # the lookahead on the DMD's SOC value (light-dark's benchmark row takes its finite-horizon
    # bilinear design's value, benchmark.lookahead_design: per branch the same quadratic form of Ψ)
    if name == "lookahead_lifted":
        model = method.lifted_models(problem, work / "models", deep_epochs=0,
                                     data_dir=work / "data", dmd_out=work / "dmd.pt",
                                     fit={"model.ridge": models.WELL_POSED_RIDGE},
                                     say=lambda *a: None)["dmd"]
        value = {"_target_": "deepksoc.policies.lookahead.LiftedValue", "model": str(model)}
        return problem.policy(spec.lookahead, name, {"value": value})  # the benchmark's option
    return problem.policy(option(spec, name), name)


def fitted(problem: Problem, spec, name: str) -> bool:
    """Whether the controller ``name`` is a fitted value's (an ``adp`` node)."""
    return name != "lookahead_lifted" and problem.fits(option(spec, name))


def option(spec, name: str) -> str:
    """The conf/policy option the benchmark builds the controller ``name`` from: the problem's
    own (``benchmark.policies``: the unknown gain's ``belief_ilqg`` is ``belief_ilqg_ddp``),
    else the option of that name."""
    return str(spec.policies.get(name, name))


def seconds(call, repeats: int, reset=None) -> float:
    """The median seconds of ``call()`` (``reset()`` before each, untimed: a policy that counts
    its steps is at the run's first step every time)."""
    times = []
    for _ in range(repeats + 1):  # the first call warms caches up, not counted
        if reset is not None:
            reset()
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return float(np.median(times[1:]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="astrom_helmersson_b05",
                    help="a conf/benchmark name (astrom_helmersson_b05)")
    ap.add_argument("--filter", default="ekf", help="ekf | ukf (ekf)")
    ap.add_argument("--batch", type=int, default=1000, help="beliefs batched (1000)")
    ap.add_argument("--controllers", nargs="+", default=list(TARGETS),
                    help=f"controllers ({' '.join(TARGETS)})")
    ap.add_argument("--repeats", type=int, default=5, help="timed calls, median (5)")
    args = ap.parse_args()
    composed = compose("benchmark", [f"benchmark={args.problem}"])
    with threads.using(composed.threads):  # the benchmark's intra-op threads
        problem = Problem.from_spec(composed.benchmark, filter=args.filter)
        rows, B, steps = measure(problem, composed.benchmark, args)
        fits = {n for n in args.controllers if fitted(problem, composed.benchmark, n)}
    built = ", ".join(f"{n} = {option(composed.benchmark, n)}" for n in args.controllers
                      if option(composed.benchmark, n) != n)
    print(f"torch {torch.__version__}, threads {composed.threads}, {args.problem} "
          f"({args.filter}), {B} beliefs batched (a CE loop's at step {steps})"
          f"{'; ' + built if built else ''}\n")
    print("| what | s per call | s per step per trajectory | / one filter prediction | target |")
    print("|---|---:|---:|---:|---|")
    base = rows["one filter prediction"]
    for name, t in rows.items():
        target = TARGETS.get(name, TARGET_OF_FITTED if name in fits else None)
        verdict = "–" if target is None else \
            f"≤ {target:.0e}: {'met' if t / B <= target else 'not met'}"
        print(f"| {name} | {t:.4f} | {t / B:.2e} | {t / base:.0f}× | {verdict} |", flush=True)


def measure(problem: Problem, spec, args) -> tuple[dict, int, int]:
    """({what: median seconds of a call}, the beliefs batched, the CE loop's step they are of)."""
    ce = problem.policy(str(spec.policies.ce_lqr))
    steps = max(1, problem.horizon // 2)
    mean, cov = visited(problem.system, problem.filter, ce, runs=args.batch, horizon=steps,
                        seed=int(problem.eval.seed))[steps]
    u = ce(mean, cov)
    rows = {"one filter prediction": seconds(
        lambda: problem.filter.predict(problem.system, Gaussian(mean, cov), u), args.repeats)}
    with tempfile.TemporaryDirectory(prefix="bench_online_") as work:
        for name in ["ce_lqr", *args.controllers]:
            policy = ce if name == "ce_lqr" else controller(problem, spec, name, Path(work))
            rows[name] = seconds(lambda p=policy: p(mean, cov), args.repeats,
                                 getattr(policy, "reset", None))
    return rows, len(mean), steps


if __name__ == "__main__":
    main()
