"""Dataset recipes (deepksoc.simulate.recipes) and rebuilding them from a dataset's metadata
(deepksoc.data.regenerate)."""

import pytest
import torch
from conftest import ce_inputs

from deepksoc import data, filters, info_state, policies, simulate, systems
from deepksoc.errors import ConfigError, DatasetError, FilterDivergenceError, ShapeError

EKF = filters.build("ekf")


class _Linear:
    """A feedback u = −k·x on the filter's mean (any policy would do)."""

    def __init__(self, k):
        self.k = torch.tensor([k], dtype=torch.float64)

    def __call__(self, mean, cov):
        return -(mean @ self.k.T)


def test_rollout_policy_equals_the_checked_ekf_stepped_by_hand(paper):
    mean0, cov0, _ = ce_inputs(paper, 4, 1)
    policy = _Linear([0.1, 0.4, 0.2])
    explore = torch.randn(4, 7, 1, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    r = simulate.rollout_policy(paper, policy, mean0, cov0, 7, exploration=explore, compile=False)
    mean, cov = mean0, cov0
    for k in range(7):
        u = policy(mean, cov) + explore[:, k]
        torch.testing.assert_close(r.u[:, k], u, rtol=1e-12, atol=1e-12)
        mean, cov = EKF.step(paper, mean, cov, u)
        torch.testing.assert_close(r.eta[:, k + 1], info_state.encode(mean, cov), rtol=1e-10,
                                   atol=1e-12)


def test_rollout_policy_refuses_bad_input(paper):
    mean0, cov0, _ = ce_inputs(paper, 2, 1)
    with pytest.raises(ShapeError, match="policy returned"):
        simulate.rollout_policy(paper, lambda m, c: m, mean0, cov0, 3)
    with pytest.raises(ShapeError, match="exploration"):
        simulate.rollout_policy(paper, _Linear([0, 0, 0]), mean0, cov0, 3,
                                exploration=torch.zeros(2, 2, 1, dtype=torch.float64))


def _closed_loop_recipe(policy, **kw):
    return simulate.ClosedLoopStates(policy=policy, **{"first": 4, "every": 3, "starts": 2,
                                                       "allow_system_mismatch": False, **kw})


SIGNALS = dict(initial_mean=simulate.GaussianMean(std=0.0, mean=0.0),
               initial_cov=simulate.ScaledPriorCov(low=1.0, high=1.0), filter=filters.EKF(),
               compile=False)


@pytest.mark.parametrize("filt", ["ekf", "ukf"])
def test_closed_loop_states_start_where_the_closed_loop_is_and_follow_the_ce_filter(paper, filt):
    policy = _Linear([0.1, 0.4, 0.2])
    recipe = _closed_loop_recipe(policy)
    quiet = simulate.GaussianInput(std=0.0, mean=0.0)
    r = recipe(paper, n_traj=6, horizon=5, input_signal=quiet,
               generator=torch.Generator().manual_seed(0),
               **{**SIGNALS, "filter": filters.build(filt)})
    assert r.eta.shape == (6, 6, 9) and r.u.shape == (6, 5, 1)
    # the starts are the η of the closed loops the same generator draws
    g = torch.Generator().manual_seed(0)
    x0 = SIGNALS["initial_mean"].sample(paper, 3, g)
    cov0 = SIGNALS["initial_cov"].sample(paper, 3, g)
    noise = simulate.sample_noise(paper, 3, 8, g, x0_mean=torch.zeros(3), x0_cov=torch.zeros(3, 3))
    noise.x0 = x0
    run = simulate.closed_loop(paper, policy, noise, mean0=paper.initial_mean.expand(3, 3), cov0=cov0,
                               filter=filters.build(filt))
    torch.testing.assert_close(r.eta[:3, 0], run.eta[:, 4])
    torch.testing.assert_close(r.eta[3:, 0], run.eta[:, 7])
    # ... and what follows is the CE filter under the policy's own inputs
    mean, cov = info_state.decode(r.eta[:, 0])
    again = simulate.rollout(paper, mean, cov, r.u, filter=filters.build(filt), compile=False)
    torch.testing.assert_close(r.eta, again.eta)
    torch.testing.assert_close(r.u, policy(*info_state.decode(r.eta[:, :-1])))


def test_closed_loop_exploration_is_seeded_and_bad_settings_are_refused(paper):
    recipe = _closed_loop_recipe(_Linear([0.1, 0.4, 0.2]))
    signal = simulate.GaussianInput(std=0.5, mean=0.0)

    def draw(seed):
        return recipe(paper, n_traj=4, horizon=4, input_signal=signal,
                      generator=torch.Generator().manual_seed(seed), **SIGNALS).u

    a, b, c = draw(0), draw(0), draw(1)
    assert torch.equal(a, b) and not torch.equal(a, c)
    with pytest.raises(ConfigError, match="multiple of data.recipe.starts"):
        recipe(paper, n_traj=5, horizon=4, input_signal=signal,
               generator=torch.Generator().manual_seed(0), **SIGNALS)
    with pytest.raises(ConfigError, match="data.recipe.every"):
        _closed_loop_recipe(_Linear([0, 0, 0]), every=0)
    with pytest.raises(ConfigError, match="policy: expected a deepksoc Policy or a function"):
        _closed_loop_recipe(None)


def test_a_diverging_closed_loop_is_named(paper):
    recipe = _closed_loop_recipe(lambda m, c: torch.full((m.shape[0], 1), float("nan"),
                                                         dtype=torch.float64))
    with pytest.raises(FilterDivergenceError, match="closed loops \\[0, 1\\]"):
        recipe(paper, n_traj=4, horizon=2, input_signal=simulate.GaussianInput(std=0.0, mean=0.0),
               generator=torch.Generator().manual_seed(0), **SIGNALS)


def test_regenerate_follows_every_target_and_setting_of_the_recipe(tmp_path, paper):
    from deepksoc.pipeline import compose, steps

    """A dataset drawn with a uniform input of nonzero mean: its regenerated held-out set uses
    that signal (not a Gaussian), and with seed offset 0 it is the dataset itself."""
    cfg = compose("simulate", ["data=many", "data.n_traj=5", "data.horizon=6", "data.seed=3",
                               f"out={tmp_path / 'u.npz'}"])
    cfg.data.input = {"_target_": "deepksoc.simulate.UniformInput", "low": 1.0, "high": 2.0}
    path, ds = steps.simulate(cfg)
    same = data.regenerate(ds.meta, paper, n_traj=5, horizon=6, seed_offset=0)
    torch.testing.assert_close(same.eta, ds.eta)
    held = data.regenerate(ds.meta, paper, n_traj=50, horizon=6)
    assert float(held.u.min()) >= 1.0 and float(held.u.max()) <= 2.0
    assert not torch.equal(held.eta[:5], ds.eta)
    with pytest.raises(DatasetError, match="no data recipe"):
        data.regenerate({"data": {"name": "old"}}, paper, n_traj=2, horizon=2)


def test_the_closed_loop_data_config_writes_a_dataset(tmp_path, paper, artefacts):
    """python -m deepksoc.simulate data=closed_loop, at tiny size, with a designed DMD policy."""
    from deepksoc.pipeline import compose, steps

    model_path = artefacts.dmd
    path, cl = steps.simulate(compose("simulate", [
        "data=closed_loop", f"data.recipe.policy.path={model_path}", "data.n_traj=6",
        "data.recipe.starts=3", "data.recipe.first=5", "data.recipe.every=2", "data.horizon=4",
        f"out={tmp_path / 'cl.npz'}"]))
    assert cl.eta.shape == (6, 5, 9)
    policy = policies.load(model_path)
    # the inputs are the policy's plus the exploration: their difference is the N(0, 0.3²) draw
    gap = cl.u - policy(*info_state.decode(cl.eta[:, :-1]))
    assert 0.05 < float(gap.std()) < 1.0
    held = data.regenerate(cl.meta, paper, n_traj=6, horizon=4)
    assert held.eta.shape == (6, 5, 9) and not torch.equal(held.eta, cl.eta)


def test_an_initial_mean_spreads_each_coordinate_by_its_own_std():
    system = systems.build("unknown_pole")
    draw = simulate.GaussianMean(std=[0.5, 0.1], mean=[0.0, 0.95])
    x = draw.sample(system, 20000, torch.Generator().manual_seed(0))
    # sample std of 20000 draws: within 2.5% of the true one with overwhelming probability
    assert x.std(0).tolist() == pytest.approx([0.5, 0.1], rel=0.025)
    assert x.mean(0).tolist() == pytest.approx([0.0, 0.95], abs=0.02)
    one = simulate.GaussianMean(std=0.5, mean=[0.0, 0.95]).sample(
        system, 20000, torch.Generator().manual_seed(0))
    assert one.std(0).tolist() == pytest.approx([0.5, 0.5], rel=0.025)
