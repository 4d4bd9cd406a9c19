"""The benchmark scripts' measurements: the numpy baseline does the simulator's work (so the
ratio compares like with like), and every rate the simulator benchmark reports is measured."""

import math

import numpy as np
import pytest
import torch

from deepksoc import simulate
from deepksoc.pipeline import throughput


def test_the_numpy_baseline_computes_the_simulators_information_states(paper):
    rng = np.random.default_rng(3)
    x0 = rng.standard_normal(3)
    a = rng.standard_normal((3, 3))
    P0 = a @ a.T + np.eye(3)
    us = 0.5 * rng.standard_normal(40)
    reference = throughput.numpy_loop(paper, x0, P0, us)
    out = simulate.rollout(paper, torch.from_numpy(x0)[None], torch.from_numpy(P0)[None],
                           torch.from_numpy(us)[None, :, None], compile=False)
    np.testing.assert_allclose(out.eta[0].numpy(), reference, rtol=1e-10, atol=1e-12)


@pytest.mark.slow  # compiles the fused kernels
def test_the_simulator_benchmark_reports_every_rate_it_names(paper):
    rates = throughput.simulator_rates(paper, "ekf", 2, 3, repeats=1, targets_only=False,
                                       eager=True)
    assert set(rates) == {"compile", "fused", "reused", "eager", "closed_loop",
                          "closed_loop_noise", "closed_loop_fused", "closed_loop_fused_noise"}
    assert all(math.isfinite(v) and v > 0 for v in rates.values()), rates
    only = throughput.simulator_rates(paper, "ekf", 2, 3, repeats=1, targets_only=True,
                                      eager=False)
    assert only["eager"] is None and only["closed_loop"] is None and only["fused"] > 0
    assert throughput.numpy_loop_rate(paper, 10) > 0


@pytest.mark.slow  # compiles the particle filter's two steps
def test_the_particle_filter_benchmark_reports_every_rate_it_names(paper):
    rates = throughput.particle_filter_rates(paper, 2, 8, 3, repeats=1)
    assert set(rates) == {"compile", "draws", "yardstick_eager", "yardstick", "in_loop_eager",
                          "in_loop"}
    assert all(math.isfinite(v) and v > 0 for v in rates.values()), rates
