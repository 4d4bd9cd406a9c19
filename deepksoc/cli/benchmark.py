"""``python -m deepksoc.benchmark``: one problem's controllers side by side
(:func:`deepksoc.benchmark.run`)."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from deepksoc import benchmark, pipeline, threads
from deepksoc.cli import _entry as entry

log = logging.getLogger("deepksoc.benchmark")

# what Ctrl-C leaves, said in one line ({run_dir}: the run's folder)
ON_CTRL_C = ("the evaluation of every controller it finished is kept in the problem's folder: "
             "the same command resumes at the next controller")


@hydra.main(version_base="1.3", config_path=entry.config_path("deepksoc.benchmark"),
            config_name="benchmark")
@entry.task("deepksoc.benchmark", interrupted=ON_CTRL_C)
@threads.of_config
def hydra_main(cfg: DictConfig) -> float:
    spec = cfg.benchmark
    out = Path(cfg.out_dir or benchmark.ROOT / spec.name)
    kept = pipeline.keep_compositions(
        None if cfg.compose_cache is None else out.parent / cfg.compose_cache)
    workers = benchmark.resolve_workers(cfg.workers, sweep=_in_sweep())
    if workers > 1:
        log.info("benchmark %s: its controllers side by side in up to %d processes of %d "
                 "thread(s) (workers=%s)", spec.name, workers, torch.get_num_threads(),
                 cfg.workers)
    try:
        rows = benchmark.run(spec, out, workers=workers)
    finally:  # a caller's own setting (the command run in a process that composes more)
        pipeline.keep_compositions(kept)
    print(benchmark.markdown(spec, rows))
    print(f"\nsummary: {out / 'summary.csv'}\nfigure: {out.parent / 'recovered.png'}")
    # for sweepers: the best mean realised cost of a controller that is not the floor
    return min(r["mean_realised"] for r in rows if r["controller"] != benchmark.FLOOR)


def _in_sweep() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def main() -> None:
    """The command line (``python -m deepksoc.benchmark``, ``deepksoc-benchmark``); a sweep over
    problems starts the slowest first (:func:`deepksoc.benchmark.sweep_slowest_first`)."""
    sys.argv[1:], order = benchmark.sweep_slowest_first(sys.argv[1:])
    if order:
        print(f"deepksoc.benchmark: {order}", file=sys.stderr)
    entry.run(hydra_main, "benchmark")
