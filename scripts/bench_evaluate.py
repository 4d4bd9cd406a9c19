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
import re
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import torch

from deepksoc import costs, evaluation, filters, policies, simulate, systems
from deepksoc.pipeline import compose, method
from deepksoc.simulate.noise import Noise, sample_noise


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1000, help="seeds (1000)")
    ap.add_argument("--horizon", type=int, default=1000, help="closed-loop steps (1000)")
    ap.add_argument("--cli", action="store_true", help="also time python -m deepksoc.evaluate (off)")
    ap.add_argument("--profile", action="store_true",
                    help="print cProfile's top 30 (cumulative) of the packaged evaluate() (off)")
    ap.add_argument("--cache", default=None,
                    help="kernel cache directory (default: a fresh temporary one, so the "
                         "package build is timed too)")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_evaluate_"))
    cache = Path(args.cache) if args.cache else work / "kernels"
    system, ekf = systems.build("paper"), filters.EKF()
    model_path = method.lifted_models("paper", "ekf", work / "models", data="paper", deep_epochs=0,
                                      cost="paper", data_dir=work / "data", train=[],
                                      say=lambda *a: None)["dmd"]
    cfg = compose("evaluate", [f"eval.model={model_path}"])
    e, cost = cfg.eval, costs.build(cfg.cost)
    settings = dict(evaluation.run_settings(e), seed=int(e.seed), filter=ekf, cost=cost)
    named = policies.evaluation_policies(cfg.policy, ["ce_lqr", "full_information"], {},
                                         system=system, filter=ekf, cost=cost,
                                         allow_system_mismatch=False, redesign=False)
    pols = {"ce_lqr": named["ce_lqr"], "soc_lqr": policies.load(model_path),
            "full_information": named["full_information"]}
    S, T = args.seeds, args.horizon
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, {S} seeds x {T} steps\n")
    print("| what | baseline (s) | this (s) | baseline / this |")
    print("|---|---:|---:|---:|")

    def row(what, base, this):
        print(f"| {what} | {base:.2f} | {this:.2f} | {base / this:.2f}× |", flush=True)

    seeds = range(int(e.seed), int(e.seed) + S)
    base = _timed(lambda: _noise_seed_by_seed(system, seeds, T))
    this = _timed(lambda: simulate.seed_noise(system, seeds, T, truncation=None, x0=e.x0))
    row("noise draw, per-seed generators (baseline: factorised per seed)", base, this)

    def run(**kw):
        return evaluation.evaluate(system, pols, n_seeds=S, horizon=T, compile=True, **{**settings, **kw})

    compiled = {}
    for label, kw in (("called", dict(fuse=False)), ("fused", {}),
                      ("packaged", dict(kernel_cache=cache))):
        first = _timed(lambda kw=kw: run(**kw))
        compiled[label] = (first, _timed(lambda kw=kw: run(**kw)))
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
        _cli_rows(model_path, S, T, cache, work)


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _noise_seed_by_seed(system, seeds, horizon) -> Noise:
    """The baseline draw: each seed's noise by sample_noise, its factors computed again."""
    parts = [sample_noise(system, 1, horizon, torch.Generator().manual_seed(s)) for s in seeds]
    return Noise(x0=torch.cat([p.x0 for p in parts]), w=torch.cat([p.w for p in parts], 2),
                 v=torch.cat([p.v for p in parts], 2), v_standard=system.state_dependent_noise)


_STAMP = re.compile(r"^\[(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3})\]")


def _cli_rows(model_path, S, T, cache, work) -> None:
    print("\n| python -m deepksoc.evaluate | run | start-up (s) | closed loops (s) | writing (s) "
          "| wall (s) |")
    print("|---|---:|---:|---:|---:|---:|")
    for label, extra in (("torch.compile", []), ("eval.kernel_cache", [f"eval.kernel_cache={cache}"])):
        for i in (1, 2):
            cmd = [sys.executable, "-m", "deepksoc.evaluate", f"eval.model={model_path}",
                   f"eval.n_seeds={S}", f"eval.horizon={T}", f"out_dir={work / 'cli' / f'{i}-{len(extra)}'}",
                   "eval.progress=false", *extra]
            start = time.time()
            out = subprocess.run(cmd, capture_output=True, text=True, check=True)
            wall = time.time() - start
            stamps = [(datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp(), line)
                      for line in (out.stdout + out.stderr).splitlines()
                      if (m := _STAMP.match(line))]
            loops_end = next(t for t, line in stamps if "closed loops done" in line)
            wrote = next(t for t, line in stamps if " - wrote " in line)
            loops = float(re.search(r"closed loops done in ([\d.]+) s",
                                    next(line for _, line in stamps if "closed loops done" in line))[1])
            print(f"| {label} | {i} | {loops_end - loops - start:.1f} | "
                  f"{loops:.1f} | {wrote - loops_end:.1f} | {wall:.1f} |", flush=True)


if __name__ == "__main__":
    main()
