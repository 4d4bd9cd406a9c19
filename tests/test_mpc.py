"""The belief-space MPC: its plan never loses to its warm start, it is LQR where LQR is optimal,
it plans along the running filter's CE dynamics, and the evaluator runs it and times it."""

import csv
import functools
import time

import pytest
import torch
from conftest import eval_settings, paper_cost

from deepksoc import design, evaluation, filters, simulate, systems
from deepksoc.policies import mpc as mpc_module
from deepksoc.policies.mpc import BeliefMPC
from deepksoc.systems import LinearSystem

COST = paper_cost()


def _mpc(system, filt="ekf", uncertainty_weight=1.0, **kw):
    settings = dict(horizon=5, iterations=3, optimizer=functools.partial(torch.optim.Adam, lr=0.05),
                    terminal="ce_lqr", model=None, terminal_steps=50,
                    starts=["warm", "ce_lqr", "zero"], random_starts=0, random_scale=0.1,
                    u_min=None, u_max=None, seed=0, compile=False)
    settings.update(kw)
    return BeliefMPC(system=system, filter=filters.build(filt),
                     cost=COST.replace(uncertainty_weight=uncertainty_weight), **settings)


def _beliefs(system, B, seed=0):
    g = torch.Generator().manual_seed(seed)
    n = system.state_dim
    mean = system.initial_mean + torch.randn(B, n, generator=g, dtype=torch.float64)
    root = torch.randn(B, n, n, generator=g, dtype=torch.float64)
    return mean, 0.3 * root @ root.transpose(-1, -2) + 0.1 * torch.eye(n, dtype=torch.float64)


LBFGS = functools.partial(torch.optim.LBFGS, lr=1.0, max_iter=60, tolerance_grad=1e-13,
                          tolerance_change=1e-15, line_search_fn="strong_wolfe")


@pytest.mark.parametrize("filt", ["ekf", "ukf"])
@pytest.mark.parametrize("system_name", ["paper", "light_dark"])
def test_plan_is_never_worse_than_its_warm_start(filt, system_name):
    """On its own objective, per trajectory, whatever the warm start (here a random one, far
    from any optimum, with a large step size that makes Adam overshoot)."""
    system = systems.build(system_name)
    mpc = _mpc(system, filt, starts=["warm"], optimizer=functools.partial(torch.optim.Adam, lr=2.0))
    mean, cov = _beliefs(system, 6)
    warm = torch.randn(6, 5, system.input_dim, generator=torch.Generator().manual_seed(1),
                       dtype=torch.float64)
    plan, j = mpc.plan(mean, cov, warm)
    j_warm = mpc.objective_of(mean, cov, warm)
    torch.testing.assert_close(j, mpc.objective_of(mean, cov, plan))
    assert bool((j <= j_warm).all())
    assert bool((j < j_warm).any())  # and the optimiser does move


def _linear():
    # stable, so that the 40-step problem is well conditioned for L-BFGS (with an unstable
    # mode its early inputs act 1.1^40 times more on the cost than its late ones)
    return LinearSystem(A=[[0.95, 0.3], [0.0, 0.8]], B=[[0.0], [1.0]], C=[[1.0, 0.0]],
                        process_cov=0.1 * torch.eye(2), measurement_cov=[[0.5]])


@pytest.mark.slow  # 40 steps of L-BFGS to convergence
def test_linear_system_long_horizon_without_uncertainty_weight_is_lqr():
    """w = 0, no terminal cost, H = 40: the open-loop optimum's first input is the LQR gain's."""
    system = _linear()
    mpc = _mpc(system, horizon=40, iterations=2, optimizer=LBFGS, uncertainty_weight=0.0,
               terminal="none", starts=["zero"])
    mean, cov = _beliefs(system, 4)
    K = design.ce_gain(system, COST).K
    # stated tolerance: L-BFGS reaches ~1e-9 relative here; the truncation at H = 40 is ~1e-8
    torch.testing.assert_close(mpc(mean, cov), -(mean @ K.T), rtol=1e-6, atol=1e-8)


def test_lqr_terminal_makes_a_short_horizon_exact():
    """With the LQR cost-to-go as terminal cost, H = 2 already gives the LQR input (Bellman)."""
    system = _linear()
    mpc = _mpc(system, horizon=2, iterations=3, optimizer=LBFGS, uncertainty_weight=0.0,
               starts=["zero"])
    mean, cov = _beliefs(system, 4)
    K = design.ce_gain(system, COST).K
    torch.testing.assert_close(mpc(mean, cov), -(mean @ K.T), rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("filt", ["ekf", "ukf"])
def test_objective_follows_the_filters_certainty_equivalence_dynamics(filt):
    """J of a plan = the stage costs along simulate.rollout (the same filter in CE mode) plus
    the terminal x̂ᵀPx̂ + w·tr(PΣ)."""
    system = systems.build("paper")
    mpc = _mpc(system, filt, uncertainty_weight=0.7)
    mean, cov = _beliefs(system, 3)
    u = 0.3 * torch.randn(3, 5, 1, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    r = simulate.rollout(system, mean, cov, u, filter=filters.build(filt), compile=False)
    x, S = r.mean, r.cov
    tr = torch.diagonal(S, dim1=-2, dim2=-1).sum(-1)
    stage = (x[:, :5] ** 2).sum(-1) + 0.7 * tr[:, :5] + (u ** 2).sum(-1)
    P = design.ce_gain(system, COST).P
    terminal = ((x[:, 5] @ P) * x[:, 5]).sum(-1) + 0.7 * (P * S[:, 5]).sum((-1, -2))
    torch.testing.assert_close(mpc.objective_of(mean, cov, u), stage.sum(1) + terminal)


def test_input_bounds_hold_and_a_run_is_reproducible():
    system = systems.build("paper")
    mpc = _mpc(system, u_min=-0.2, u_max=0.2, random_starts=2)
    noise = simulate.seed_noise(system, [1, 2, 3], 8, truncation=None, x0="zero")
    a = simulate.closed_loop(system, mpc, noise, compile=False)
    b = simulate.closed_loop(system, mpc, noise, compile=False)  # reset: no warm start carried
    assert float(a.u.abs().max()) <= 0.2
    assert torch.equal(a.u, b.u)


@pytest.mark.slow  # a compilation
def test_the_compiled_objective_plans_what_the_eager_one_does(monkeypatch):
    """policy.mpc.compile: J and its gradient from the compiled stages and their pull-backs
    (H = 3 in chunks of 2: a chunk and a shorter last one, small to compile; a batch padded to
    its power of two) equal autograd's
    through the eager objective to rounding, so the closed loops they drive do too; prepare
    runs (and times) the compiled plans before the loop times the policy, and a run compiles
    each kernel once."""
    system = systems.build("light_dark")
    monkeypatch.setattr(mpc_module, "_CHUNK", 2)
    eager, fast = (_mpc(system, horizon=3, iterations=4, compile=c) for c in (False, True))
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    # 33 plans pad to 64 rows, as the closed loop's later plans below do
    mean, cov = _beliefs(system, 33, seed=2)
    u = 0.3 * torch.randn(33, 3, system.input_dim, generator=torch.Generator().manual_seed(4),
                          dtype=torch.float64)
    u[3] = float("nan")  # a plan whose J is not finite: no gradient from it, none to others
    for a, b in zip(eager._value_and_gradient(mean, cov, u), fast._value_and_gradient(mean, cov, u)):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12, equal_nan=True)
    # 11 seeds: the first plan's 2 starts (the warm start is the CE rollout) are 22 rows, the
    # later plans' 3 starts 33; the beliefs a chunk returns come back in inductor's layout
    noise = simulate.seed_noise(system, list(range(1, 12)), 6, truncation=None, x0="prior")
    fast_run = simulate.closed_loop(system, fast, noise, compile=False)
    # each kernel (a chunk of 2 stages and the last of 1, and their pull-backs) compiled once:
    # one batch shape for every plan, one layout of its inputs
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] - graphs == 4
    slow_run = simulate.closed_loop(system, eager, noise, compile=False)
    assert fast.compile_seconds > 0 and eager.compile_seconds == 0  # prepare ran (timed) first
    torch.testing.assert_close(fast_run.u, slow_run.u, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("timing", ["predicted", "current"])
def test_the_information_gain_is_half_the_log_ratio_of_the_covariances_the_measurement_divides(
        timing):
    """dual_mpc's term: ½ log det(Σ_before Σ_after⁻¹) of a step's measurement, Σ_before the
    covariance it updates (after the prediction with u under current timing) and Σ_after the
    filter's own update of it (on a linear system exact, whatever y)."""
    system = _linear()
    filt = filters.EKF(timing=timing)
    mpc = _mpc(system, filt=filt, probing=1.0)
    mean, cov = _beliefs(system, 6)
    u = torch.randn(6, 1, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    before = filters.Gaussian(mean, cov)
    if timing == "current":
        before = filt.predict(system, before, u)
    after, _ = filt.update(system, before, u, torch.zeros(6, 1, dtype=torch.float64))
    expected = 0.5 * (torch.logdet(before.cov) - torch.logdet(after.cov))
    assert bool((expected > 0).all())
    torch.testing.assert_close(mpc.information_gain(mean, cov, u), expected, rtol=1e-12,
                               atol=1e-14)


@pytest.mark.slow  # a compilation
def test_one_compilation_of_dual_mpc_serves_every_probing_weight(monkeypatch):
    """ρ is an input of the compiled kernels, not a constant of their graph: a second dual MPC
    with another ρ compiles no kernel anew (inductor's cache serves it), and each plans what
    the eager objective does."""
    system = systems.build("light_dark")
    monkeypatch.setattr(mpc_module, "_CHUNK", 2)
    mean, cov = _beliefs(system, 5, seed=2)
    u = 0.3 * torch.randn(5, 2, system.input_dim, generator=torch.Generator().manual_seed(4),
                          dtype=torch.float64)
    misses = []
    for rho in (0.5, 3.0):
        eager, fast = (_mpc(system, horizon=2, iterations=1, probing=rho, compile=c)
                       for c in (False, True))
        for a, b in zip(eager._value_and_gradient(mean, cov, u),
                        fast._value_and_gradient(mean, cov, u)):
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
        misses.append(torch._dynamo.utils.counters["inductor"]["fxgraph_cache_miss"])
    assert misses[1] == misses[0]


def test_mpc_plans_with_the_loops_filter_or_is_refused():
    system = systems.build("paper")
    mpc = _mpc(system, "ukf")
    assert mpc.planning_filter == mpc.record.filter == filters.build("ukf", system)
    from deepksoc.errors import ConfigError, FilterMismatchError

    with pytest.raises(FilterMismatchError, match="ukf"):
        evaluation.evaluate(system, {"mpc": mpc}, n_seeds=1, horizon=2, seed=0, x0="zero",
                          **eval_settings())
    with pytest.raises(ConfigError, match="filter=pf: the particle filter has no certainty"):
        _mpc(system, "pf")


class _Sleeper:
    """u = 0 after a known wall time per call."""

    def __init__(self, seconds):
        self.seconds = seconds

    def __call__(self, mean, cov):
        time.sleep(self.seconds)
        return mean.new_zeros(mean.shape[0], 1)


def test_online_compute_is_the_policys_time_per_step_per_trajectory():
    system = systems.build("paper")
    ev = evaluation.evaluate(system, {"sleeper": _Sleeper(0.02), "instant": _Sleeper(0.0)},
                           n_seeds=4, horizon=5, seed=0, x0="zero", compile=False,
                           **eval_settings())
    slow, fast = ev.column("sleeper", "online_compute"), ev.column("instant", "online_compute")
    assert (slow >= 0.02 / 4).all() and (slow < 0.02).all()  # per trajectory: the call / B
    assert (fast < slow).all()


def test_evaluate_runs_the_configured_mpc(tmp_path):
    from deepksoc.pipeline import compose, steps

    cfg = compose("evaluate", ["eval.policies=[ce_lqr,mpc]", "policy.mpc.horizon=3",
                               "policy.mpc.iterations=2", "policy.mpc.compile=false",
                               "eval.n_seeds=2", "eval.horizon=4", "eval.progress=false"])
    ev, paths = steps.evaluate(cfg, tmp_path)
    with open(paths["results"]) as fh:
        rows = list(csv.DictReader(fh))
    mpc_rows = [r for r in rows if r["policy"] == "mpc"]
    assert len(mpc_rows) == 2
    assert all(float(r["online_compute"]) > 0 for r in rows)
    # its design objective is the wide-sense cost (w = 1): the same column, the same numbers
    for r in mpc_rows:
        assert float(r["design_objective"]) == pytest.approx(float(r["wide_sense_cost"]))
    assert "online_compute" in paths["summary"].read_text()


def test_lifted_terminal_of_one_step_is_the_wide_sense_stage_cost(tmp_path, artefacts):
    """terminal=lifted with M = 1 is one stage of the lifted LQR policy u = −KΨ:
    Ψᵀ𝒬Ψ + uᵀRu = x̂_HᵀQx̂_H + w·tr(QΣ_H) + ‖KΨ(η_H)‖² (η is the first block of Ψ and
    𝒬 = blkdiag(Q**, 0)), K the model's gain for the same w."""
    from deepksoc import models

    system = systems.build("paper")
    path = artefacts.dmd
    model = models.load_model(path)
    K = design.lifted_gain(model, COST.replace(uncertainty_weight=0.7), discount=None).K
    lifted = _mpc(system, uncertainty_weight=0.7, terminal="lifted", model=str(path),
                  terminal_steps=1)
    bare = _mpc(system, uncertainty_weight=0.7, terminal="none")
    mean, cov = _beliefs(system, 3)
    u = 0.3 * torch.randn(3, 5, 1, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    end = simulate.rollout(system, mean, cov, u, compile=False)
    x, S = end.mean[:, 5], end.cov[:, 5]
    psi = model.encode(end.eta[:, 5])
    expected = ((x ** 2).sum(-1) + 0.7 * torch.diagonal(S, dim1=-2, dim2=-1).sum(-1)
                + ((psi @ K.T) ** 2).sum(-1))
    torch.testing.assert_close(lifted.objective_of(mean, cov, u) - bare.objective_of(mean, cov, u),
                               expected)
