"""The per-step thread count (deepksoc.threads): each entry point's ``threads`` key sets
torch's intra-op threads for the step and restores the caller's afterwards (the measured
defaults: scripts/bench_threads.py, docs/speed.md)."""

import os

import pytest
import torch
from omegaconf import OmegaConf

from deepksoc import threads
from deepksoc.errors import ConfigError
from deepksoc.pipeline import compose, steps, training


def test_using_sets_the_count_and_restores_the_callers_even_on_an_error():
    before = torch.get_num_threads()
    with threads.using(1) as n:
        assert n == 1 and torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError), threads.using(1):
        raise RuntimeError("inside")
    assert torch.get_num_threads() == before
    with threads.using(None) as n:  # None: torch's own setting, untouched
        assert n == before and torch.get_num_threads() == before


def test_a_count_above_the_cores_is_capped_and_a_bad_one_refused_by_key():
    assert threads.resolve(10_000) == (os.cpu_count() or 1)
    for bad in (0, -1, "two", 1.5):
        with pytest.raises(ConfigError, match="threads"):
            threads.resolve(bad)


def test_a_decorated_step_runs_on_its_configs_count():
    seen = []

    @threads.of_config
    def step(cfg):
        seen.append(torch.get_num_threads())
        return "done"

    before = torch.get_num_threads()
    assert step(OmegaConf.create({"threads": 1})) == "done" and seen == [1]
    assert torch.get_num_threads() == before


@pytest.mark.parametrize("entry,step", [("simulate", steps.simulate), ("fit", steps.fit),
                                        ("design", steps.design_gain),
                                        ("evaluate", steps.evaluate),
                                        ("train", training.train), ("search", training.search)])
def test_every_step_reads_its_threads_key(entry, step):
    """Each entry point's config has the key (with the measured default) and its step is
    wrapped by threads.of_config."""
    value = compose(entry, []).threads
    assert value is None or threads.resolve(value) >= 1
    assert getattr(step, "__wrapped__", None) is not None
    assert compose(entry, ["threads=1"]).threads == 1
