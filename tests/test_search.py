"""Direct policy search (deepksoc.search): it lowers the realised cost of its start policy,
its checkpoint loads as a policy giving the same inputs, the evaluator runs it, and bad
settings are refused by name."""

import shutil

import numpy as np
import pytest
import torch
from conftest import eval_settings, paper_cost

from deepksoc import evaluation, filters, info_state, policies, search, simulate, systems
from deepksoc.errors import ConfigError, FilterMismatchError, ModelFileError
from deepksoc.pipeline import compose, training
from deepksoc.policies import searched

SHORT = ["search.n_seeds=64", "search.window=20", "search.burn_in=10", "search.episode=100",
         "search.steps_per_epoch=4", "search.val_seeds=32", "search.val_horizon=200",
         "trainer.max_epochs=2", "trainer.enable_progress_bar=false"]


def _search(tmp_path, *overrides):
    cfg = compose("search", [*SHORT, *overrides])
    return training.search(cfg, tmp_path)


@pytest.fixture(scope="module")
def affine_run(tmp_path_factory):
    return _search(tmp_path_factory.mktemp("affine"))


@pytest.mark.slow  # the search of the module fixture: 8 optimiser steps of 64 closed loops
def test_the_search_lowers_the_realised_cost_of_its_start_policy(affine_run):
    # the start is CE-LQR (far from the best affine policy with the eKF on the paper's plant);
    # best_cost and start_cost are measured on the same validation seeds and noise
    assert affine_run["best_cost"] < 0.95 * affine_run["start_cost"]
    assert affine_run["best"].is_file() and affine_run["last"].is_file()
    assert list(affine_run["tb_dir"].glob("events.out.tfevents.*"))


@pytest.mark.slow
def test_a_checkpoint_loads_as_a_policy_that_gives_identical_inputs(affine_run, paper):
    loaded = policies.load(affine_run["best"], system=paper)
    assert isinstance(loaded, searched.SearchedPolicy)
    assert loaded.record.filter == filters.EKF() and loaded.state_dim == 3
    assert loaded.record.source == str(affine_run["best"]) and loaded.objective.on_true_state
    blob = torch.load(affine_run["best"], weights_only=True)
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(16, 3, generator=g, dtype=torch.float64)
    M = torch.randn(16, 3, 3, generator=g, dtype=torch.float64)
    cov = M @ M.transpose(1, 2) + 0.1 * torch.eye(3, dtype=torch.float64)
    eta = info_state.encode(mean, cov)
    G, b = blob["state_dict"]["policy.gain"], blob["state_dict"]["policy.bias"]
    torch.testing.assert_close(loaded(mean, cov), -(eta @ G.T + b), rtol=0, atol=1e-13)
    # its validation cost is what the evaluator's loop gives it on the validation seeds
    hp = blob["hyper_parameters"]
    seeds = range(hp["val_seed"], hp["val_seed"] + hp["val_seeds"])
    again = search.validation_cost(paper, loaded, seeds=seeds, horizon=hp["val_horizon"],
                                   x0=hp["x0"], truncation=hp["truncation"],
                                   cost=paper_cost(), cap=hp["cost_cap"])
    assert again == pytest.approx(affine_run["best_cost"], rel=1e-9)


@pytest.mark.slow
def test_the_evaluator_runs_a_searched_policy_and_refuses_it_with_another_filter(affine_run, paper):
    loaded = policies.load(affine_run["best"])
    ev = evaluation.evaluate(paper, {"search": loaded}, n_seeds=4, horizon=50, seed=10_000,
                           x0="zero", **eval_settings())
    assert all(r["realised_cost"] == r["design_objective"] for r in ev.rows)  # it minimises that
    with pytest.raises(FilterMismatchError, match="eKF"):
        evaluation.evaluate(paper, {"search": loaded}, n_seeds=2, horizon=10, seed=0, x0="zero",
                          **eval_settings(filter=filters.build("ukf")))


@pytest.mark.slow
def test_the_mlp_starts_at_the_ce_lqr_gain_and_trains(tmp_path, paper):
    out = _search(tmp_path, "search_policy=mlp", "search_policy.width=8", "trainer.max_epochs=1",
                  "search.steps_per_epoch=2")
    loaded = policies.load(out["best"])
    assert loaded.net.net is not None and out["best_cost"] <= out["start_cost"] + 1e-9


@pytest.mark.parametrize("overrides, needle", [
    (["search.window=0"], "search.window must be a positive integer"),
    (["search.burn_in=-1"], "search.burn_in"),
    (["search_policy=mlp", "search_policy.width=0"], "search_policy=mlp needs width >= 1"),
    (["search_policy.policy=tree"], "search_policy.policy"),
    (["search.resume=/nonexistent/last.ckpt"], "search.resume: no such checkpoint"),
])
def test_bad_settings_are_refused_by_name(tmp_path, overrides, needle):
    with pytest.raises((ConfigError, ModelFileError), match=needle):
        _search(tmp_path, *overrides)


@pytest.mark.slow
def test_resuming_from_a_run_of_other_settings_is_refused(tmp_path, affine_run):
    """A finished run is never continued; a killed one only with its own settings."""
    with pytest.raises(ConfigError, match=r"search.resume: .*last.ckpt belongs to the finished "
                                          r"search run in .*another configuration"):
        _search(tmp_path, "search.window=30", f"search.resume={affine_run['last']}")
    killed = tmp_path / "killed" / "checkpoints"  # its run folder has no finished marker
    killed.mkdir(parents=True)
    shutil.copy(affine_run["last"], killed / "last.ckpt")
    with pytest.raises(ModelFileError, match="window: checkpoint 20 vs this run 30"):
        _search(tmp_path, "search.window=30", f"search.resume={killed / 'last.ckpt'}")
    # left in its own folder, found without search.resume: refused by the command line, which
    # does not replace; replaced by the library's steps (a changed setting is a new run)
    with pytest.raises(ModelFileError, match="window: checkpoint 20 vs this run 30"):
        training.search(compose("search", [*SHORT, "search.window=30"]), killed.parent)
    fresh = training.search(compose("search", [*SHORT, "search.window=30"]), killed.parent,
                            replace=True)
    hp = torch.load(fresh["best"], weights_only=True)["hyper_parameters"]
    assert hp["window"] == 30 and fresh["metrics"]["best_cost"] == fresh["best_cost"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["light_dark", "unknown_gain"])
def test_the_search_runs_on_the_dual_control_systems(tmp_path, name):
    out = _search(tmp_path, f"system={name}", "search.x0=prior", "trainer.max_epochs=1",
                  "search.steps_per_epoch=2")
    assert out["best"].is_file()
    assert policies.load(out["best"], system=systems.build(name)).state_dim == 2


def test_validation_counts_a_diverged_or_exploding_seed_at_the_cap(paper):
    """Where some seeds blow up the mean is infinite for every policy; capped, a diverged seed
    counts as the cap and the others as themselves, up to the cap."""
    class HalfBroken(simulate.Policy):
        record = simulate.PolicyRecord(filter=filters.EKF())

        def __call__(self, mean, cov, true_state=None):
            u = -mean[:, 1:2]
            u[: mean.shape[0] // 2] = float("nan")  # seeds 0..3 diverge at the first step
            return u

    cap = 12.0
    cost = search.validation_cost(paper, HalfBroken(), seeds=range(8), horizon=20, x0="zero",
                                  truncation=None, cost=paper_cost(), cap=cap)
    ev = evaluation.evaluate(paper, {"ok": lambda m, c: -m[:, 1:2]}, n_seeds=8, horizon=20, seed=0,
                           x0="zero", **eval_settings())
    others = np.minimum(ev.column("ok", "realised_cost")[4:], cap)  # the rows run independently
    assert cost == pytest.approx((4 * cap + others.sum()) / 8, rel=1e-12)


@pytest.mark.slow  # a search run
def test_a_search_on_a_base_policy_starts_at_it_and_keeps_it_unless_clearly_beaten(tmp_path, paper,
                                                                                    monkeypatch):
    """search.base=ce_lqr: the policy is CE-LQR plus terms that start at zero; a search that
    cannot move (a learning rate of 1e-12) is no evidence against its start, so best.ckpt is
    the start (epoch 0, its validation cost the start's), and it loads back, base rebuilt, to
    the inputs of CE-LQR itself. Two validations (the start's, the epoch's): the end judges the
    best checkpoint on its epoch's costs, not on a third."""
    from deepksoc.search.module import PolicySearchModule

    validations = []
    validate = PolicySearchModule.validation_costs
    monkeypatch.setattr(PolicySearchModule, "validation_costs",
                        lambda self, policy=None: validations.append(1) or validate(self, policy))
    out = _search(tmp_path, "search.base=ce_lqr", "search_policy=mlp", "search_policy.lr=1e-12",
                  "trainer.max_epochs=1")
    assert len(validations) == 2
    assert out["metrics"]["best_epoch"] == 0 and out["best_cost"] == out["start_cost"]
    loaded = policies.load(out["best"], system=paper)
    assert isinstance(loaded.net.base, policies.CELQR)
    ce = policies.CELQR.from_plant(system=paper, filter=filters.EKF(), cost=paper_cost())
    g = torch.Generator().manual_seed(1)
    mean = torch.randn(16, 3, generator=g, dtype=torch.float64)
    M = torch.randn(16, 3, 3, generator=g, dtype=torch.float64)
    cov = M @ M.transpose(1, 2) + 0.1 * torch.eye(3, dtype=torch.float64)
    torch.testing.assert_close(loaded(mean, cov), ce(mean, cov), rtol=0, atol=1e-12)


def test_clearly_better_asks_for_more_than_a_lower_mean():
    g = torch.Generator().manual_seed(0)
    start = 1.0 + torch.rand(400, generator=g, dtype=torch.float64)
    noise = 0.1 * torch.randn(400, generator=g, dtype=torch.float64)
    assert not search.loop.clearly_better(start, start)             # the same policy
    assert search.loop.clearly_better(start - 0.05, start)          # lower on every seed
    assert not search.loop.clearly_better(start + noise - noise.mean() - 1e-4, start)  # by noise
    assert search.loop.clearly_better(start + noise - 0.05, start)  # 0.05 ≫ 2 × 0.1/√400


def test_ratio_features_are_the_estimate_in_units_of_its_uncertainty():
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(8, 3, generator=g, dtype=torch.float64)
    M = torch.randn(8, 3, 3, generator=g, dtype=torch.float64)
    cov = M @ M.transpose(1, 2) + 0.1 * torch.eye(3, dtype=torch.float64)
    eta = info_state.encode(mean, cov)
    features = searched.RatioFeatures(coordinates=[2, 0])
    phi = features(eta)
    sigma = torch.diagonal(cov, dim1=-2, dim2=-1).sqrt()
    assert features.dim(3) == phi.shape[-1] == info_state.eta_dim(3) + 4
    torch.testing.assert_close(phi[:, :9], eta)
    torch.testing.assert_close(phi[:, 9:11], mean[:, [2, 0]] / sigma[:, [2, 0]])
    torch.testing.assert_close(phi[:, 11:], sigma[:, [2, 0]].log())


@pytest.mark.slow  # a search run and two short evaluations
def test_a_base_that_counts_its_steps_counts_the_search_episode(tmp_path):
    """Light-dark's CE controller is the finite horizon's time-varying gains: as a search's base
    (its node as the benchmark's problem composes it) it is restarted with every episode, so a
    search kept at its start realises exactly what the finite-horizon CE controller does."""
    from deepksoc import config
    from deepksoc.pipeline.problem import Problem

    light = Problem.named("light_dark_terminal")
    node = config.container(light.policy_node("ce_lqr_finite_horizon"))
    best = light.search("affine", tmp_path, {
        "search.base": node, "search_policy.lr": 1e-12, "trainer.max_epochs": 1,
        "search.n_seeds": 32, "search.steps_per_epoch": 2, "search.val_seeds": 16})
    loaded = policies.load(best, system=light.system)
    ev = light.evaluate({"searched": loaded, "ce": light.policy("ce_lqr_finite_horizon")}, n_seeds=6)
    np.testing.assert_allclose(ev.column("searched", "realised_cost"),
                               ev.column("ce", "realised_cost"), rtol=1e-12)


def test_last_ckpt_is_the_last_epochs_even_after_epochs_that_did_not_improve(tmp_path):
    """Lightning writes save_last's file only beside an improving epoch's checkpoint: a run
    killed after epochs that did not improve would resume from the last one that did and do
    the epochs since again (training._LastEveryEpoch), and no last-v1.ckpt is left beside it."""
    tiny = ["search.n_seeds=16", "search.window=5", "search.burn_in=2", "search.episode=20",
            "search.steps_per_epoch=2", "search.val_seeds=4", "search.val_horizon=20",
            "trainer.max_epochs=4", "trainer.enable_progress_bar=false", "search_policy=mlp",
            "search_policy.width=8", "filter=ukf"]
    out = training.search(compose("search", tiny), tmp_path)
    last = torch.load(out["last"], weights_only=True)
    history = last["callbacks"]["_Finish"]["history"]
    costs = [history[str(e)]["val/realised_cost"] for e in range(4)]
    # what makes the test bite: the last epoch is not the best one
    assert costs[-1] > min(costs)
    assert last["epoch"] == 3
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["best.ckpt", "last.ckpt"]
