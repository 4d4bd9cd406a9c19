"""How many intra-op threads torch uses for a step: each entry point's ``threads`` key.

The models and batches of this package are small enough that torch's default (one thread per
core) often costs more than it gives, and far more when another job shares the cores:
training the paper's deep Koopman model on a 2-core machine beside another 2-thread job took
3.5 s per epoch on one thread and 8.5–15.7 s on two. The CE rollouts and the closed loop, with
10⁴–10⁶ trajectories per kernel call, do gain from a second thread. The defaults in each entry
point's YAML come from ``python scripts/bench_threads.py`` (the table is in docs/speed.md).

A compiled kernel is specialised to the thread count it was compiled under; dynamo guards on it,
so a step run on another count compiles its own kernels once.
"""

from __future__ import annotations

import contextlib
import functools
import os

import torch

from deepksoc import checks


def resolve(count, key: str = "threads") -> int | None:
    """``count`` checked (a positive integer, or None for torch's default), at most the cores."""
    if count is None:
        return None
    return min(checks.positive_int(key, count), os.cpu_count() or 1)


@contextlib.contextmanager
def using(count, key: str = "threads"):
    """Run the block with torch on ``count`` intra-op threads (None: leave torch's setting),
    restoring the previous count after it."""
    n = resolve(count, key)
    before = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(n)
    try:
        yield n or before
    finally:
        torch.set_num_threads(before)


def of_config(step):
    """Decorate a pipeline step ``step(cfg, ...)`` to run on its config's ``threads``."""

    @functools.wraps(step)
    def run(cfg, *args, **kwargs):
        with using(cfg.get("threads"), "threads"):
            return step(cfg, *args, **kwargs)

    return run
