"""Seconds of each step on 1 and 2 torch threads, alone and beside another 2-thread job: where
the entry points' ``threads`` defaults come from (docs/speed.md).

    python scripts/bench_threads.py [--counts 1 2] [--repeats 2] [--alone-only]
"""

from __future__ import annotations

# isort: off
import deepksoc  # noqa: F401 -- first: its OpenMP wait policy must precede torch's loading
# isort: on
import argparse
import contextlib
import os
import tempfile
from pathlib import Path

import torch

from deepksoc import filters, simulate
from deepksoc.pipeline import throughput, training
from deepksoc.pipeline.problem import Problem


def workloads(tmp: Path) -> dict:
    """{(step, size): work(count) -> seconds or None}, each the step as the pipeline runs it."""
    problem = Problem.of("paper", data="many")
    system, ekf = problem.system, filters.EKF()
    path = problem.dataset(tmp / "many200.npz", {"data.n_traj": 200})
    runs = iter(range(10**6))

    def fresh() -> Path:
        return tmp / f"run{next(runs)}"

    def train(count):
        return problem.train(path, fresh(), {"trainer.max_epochs": 2, "threads": count}
                             )["metrics"]["train_seconds"] / 2

    def search(count):
        cfg = problem.config("search", {"trainer.max_epochs": 1, "threads": count,
                                        "trainer.enable_progress_bar": False})
        return training.search(cfg, fresh())["seconds"]

    def rollout(B, T):
        g = torch.Generator().manual_seed(0)
        m0, c0, u = simulate.sample_ce_inputs(
            system, B, T, input_signal=simulate.GaussianInput(std=0.5, mean=0.0),
            initial_mean=simulate.GaussianMean(std=2.0, mean=0.0),
            initial_cov=simulate.DiagUniformCov(low=0.05, high=2.0), generator=g)

        def work(count):
            simulate.rollout(system, m0, c0, u, filter=ekf, compile=True)

        return work

    pols = {p: problem.policy(p) for p in ("ce_lqr", "full_information")}

    def closed_loop(seeds, steps):
        def work(count):
            problem.evaluate(pols, n_seeds=seeds, horizon=steps, seed=0)

        return work

    return {("train: one epoch", "200 × 100 trajectories, windows of 30"): train,
            ("search: one epoch", "25 steps of 256 loops × 50 + validation 64 × 1000"): search,
            ("simulate: CE rollout", "2000 × 100 (data=many)"): rollout(2000, 100),
            ("simulate: CE rollout", "10⁵ × 20"): rollout(100_000, 20),
            ("evaluate: closed loops", "CE-LQR + full information, 200 seeds × 1000 (the demo's)"):
                closed_loop(200, 1000),
            ("evaluate: closed loops", "CE-LQR + full information, 2000 seeds × 200"):
                closed_loop(2000, 200)}


def table(results: dict, counts) -> str:
    lines = ["| step | size | " + " | ".join(f"{c} thread{'s' * (c > 1)} (s)" for c in counts)
             + f" | {counts[-1]} / {counts[0]} |", "|---|---|" + "---:|" * (len(counts) + 1)]
    for (step, size), secs in results.items():
        lines.append(f"| {step} | {size} | " + " | ".join(f"{secs[c]:.2f}" for c in counts)
                     + f" | {secs[counts[-1]] / secs[counts[0]]:.2f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", type=int, nargs="+", default=[1, 2], help="thread counts (1 2)")
    ap.add_argument("--repeats", type=int, default=2, help="timings per cell, the best kept (2)")
    ap.add_argument("--alone-only", action="store_true", help="skip the runs beside a job (off)")
    args = ap.parse_args()
    print(f"torch {torch.__version__}, {os.cpu_count()} cores, float64, paper system, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}\n")
    with tempfile.TemporaryDirectory() as tmp:
        work = workloads(Path(tmp))
        for beside in (False,) if args.alone_only else (False, True):
            with throughput.neighbour() if beside else contextlib.nullcontext():
                results = {k: throughput.seconds_on_threads(w, args.counts, repeats=args.repeats)
                           for k, w in work.items()}
            print(f"\n## {'beside another 2-thread job' if beside else 'alone'}\n")
            print(table(results, args.counts), flush=True)


if __name__ == "__main__":
    main()
