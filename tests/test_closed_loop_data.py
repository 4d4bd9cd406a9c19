"""scripts/closed_loop_data.py: CE continuations from closed-loop states."""

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import closed_loop_data  # noqa: E402

from deepksoc import evaluate, info_state, policies, simulate  # noqa: E402


def test_continuations_start_at_closed_loop_states_and_follow_the_ce_filter(paper):
    zero = policies.ZeroInput(1)
    eta, u, starts = closed_loop_data.generate(paper, zero, loops=3, first=4, every=3, n_starts=2,
                                               horizon=6, explore=0.0, seed=0)
    assert starts == [4, 7] and eta.shape == (6, 7, 9) and u.shape == (6, 6, 1)
    # the starts are the closed loop's own η (same seeds, same policy) ...
    run = simulate.closed_loop(paper, zero, evaluate.seed_noise(paper, range(40_000, 40_003), 8,
                                                                x0="zero"))
    torch.testing.assert_close(eta[:3, 0], run.eta[:, 4])
    torch.testing.assert_close(eta[3:, 0], run.eta[:, 7])
    # ... and what follows is the CE rollout under the policy's inputs
    mean0, cov0 = info_state.decode(eta[:, 0])
    ce = simulate.rollout(paper, mean0, cov0, u, compile=False)
    torch.testing.assert_close(eta, ce.eta)


def test_exploration_is_seeded(paper):
    zero = policies.ZeroInput(1)
    kw = dict(loops=2, first=2, every=2, n_starts=2, horizon=4, explore=0.5)
    a = closed_loop_data.generate(paper, zero, seed=0, **kw)[1]
    b = closed_loop_data.generate(paper, zero, seed=0, **kw)[1]
    c = closed_loop_data.generate(paper, zero, seed=1, **kw)[1]
    assert torch.equal(a, b) and not torch.equal(a, c) and float(a.abs().max()) > 0
