"""Closed-loop evaluation speed: S seeds x N steps of the paper system, CE-LQR, SOC-LQR (DMD)
and the full-information floor, every row beside its baseline in the same run.

Rows: the per-seed noise draw (against drawing each seed's noise with its own factorisations,
the way it was drawn before); ``evaluate()`` end to end with the policies called in Python
between the fused filter steps (the baseline), fused into the step (torch.compile), and fused
with the kernel loaded from a package (``kernel_cache``); the compilation of each reported
apart. ``--cli`` adds ``python -m deepksoc.evaluate`` run twice without and twice with
``eval.kernel_cache``, each split into start-up, closed loops and writing, from its log.

Targets (issue 24): evaluate() <= 1 s; the CLI's second run <= 3 s beyond its start-up.

    python scripts/bench_evaluate.py [--seeds 1000] [--horizon 1000] [--cli] [--profile]
                                     [--cache DIR]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import tempfile
import time
from pathlib import Path

import torch

from deepksoc import policies, simulate
from deepksoc.pipeline import method, throughput
from deepksoc.pipeline.problem import Problem


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1000, help="seeds (1000)")
    ap.add_argument("--horizon", type=int, default=1000, help="closed-loop steps (1000)")
    ap.add_argument("--cli", action="store_true", help="also time python -m deepksoc.evaluate (off)")
    ap.add_argument("--profile", action="store_true", help="cProfile's top 30 of the packaged run")
    ap.add_argument("--cache", default=None, help="kernel cache directory (a fresh one: its build timed)")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_evaluate_"))
    cache = Path(args.cache) if args.cache else work / "kernels"
    problem = Problem.of("paper")  # the authors' data, the paper's cost, eval and eKF
    model = method.lifted_models(problem, work / "models", deep_epochs=0, data_dir=work / "data",
                                 say=lambda *a: None)["dmd"]
    pols = {"ce_lqr": problem.policy("ce_lqr"), "soc_lqr": policies.load(model),
            "full_information": problem.policy("full_information")}
    S, T = args.seeds, args.horizon
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, {S} seeds x {T} steps\n")
    print("| what | baseline (s) | this (s) | baseline / this |\n|---|---:|---:|---:|")

    def row(what, base, this):
        print(f"| {what} | {base:.2f} | {this:.2f} | {base / this:.2f}× |", flush=True)

    seeds = range(int(problem.eval.seed), int(problem.eval.seed) + S)
    row("noise draw, per-seed generators (baseline: factorised per seed)",
        timed(lambda: throughput.noise_seed_by_seed(problem.system, seeds, T)),
        timed(lambda: simulate.seed_noise(problem.system, seeds, T, truncation=None,
                                          x0=problem.eval.x0)))

    def run(**kw):
        return problem.evaluate(pols, n_seeds=S, horizon=T, compile=True, **kw)

    compiled = {label: (timed(lambda kw=kw: run(**kw)), timed(lambda kw=kw: run(**kw)))
                for label, kw in (("called", dict(fuse=False)), ("fused", {}),
                                  ("packaged", dict(kernel_cache=cache)))}
    base = compiled["called"][1]
    row("evaluate(): policies called in Python (baseline) / fused, torch.compile", base,
        compiled["fused"][1])
    row("evaluate(): policies called in Python (baseline) / fused, kernel from its package", base,
        compiled["packaged"][1])
    print("\nfirst call, compilation included (s): " + ", ".join(
        f"{k} {v[0]:.1f}" for k, v in compiled.items())
          + f" (packaged: {'built' if not args.cache else 'loaded or built'} in {cache})")
    print(f"target evaluate() <= 1 s: {'met' if compiled['packaged'][1] <= 1 else 'NOT met'}")
    if args.profile:
        profile = cProfile.Profile()
        profile.runcall(run, kernel_cache=cache)
        pstats.Stats(profile).sort_stats("cumulative").print_stats(30)
    if args.cli:
        print("\n| python -m deepksoc.evaluate | run | start-up (s) | closed loops (s) | writing (s) "
              "| wall (s) |\n|---|---:|---:|---:|---:|---:|")
        for label, extra in (("torch.compile", []), ("eval.kernel_cache", [f"eval.kernel_cache={cache}"])):
            for i in (1, 2):
                p = throughput.cli_phases([
                    sys.executable, "-m", "deepksoc.evaluate", f"eval.model={model}",
                    f"eval.n_seeds={S}", f"eval.horizon={T}", "eval.progress=false",
                    f"out_dir={work / 'cli' / f'{i}-{len(extra)}'}", *extra])
                print(f"| {label} | {i} | {p['start-up']:.1f} | {p['closed loops']:.1f} | "
                      f"{p['writing']:.1f} | {p['wall']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
