"""The classic dual-control problem and its reference controllers: Åström–Helmersson's exact
posterior, the literature's laws against hand computations of a step, the belief DP against
a problem with a known solution (scalar LQG) and against the law it should not lose to."""

import math

import numpy as np
import pytest
import torch

from deepksoc import filters, simulate, systems
from deepksoc.costs import Cost
from deepksoc.errors import ConfigError
from deepksoc.policies import belief_dp, dual_laws
from deepksoc.systems import LinearSystem

CURRENT = filters.EKF(timing="current")
AH_COST = Cost(weighting="paper", Q=[[1.0, 0.0], [0.0, 0.0]], R=[[1e-6]], uncertainty_weight=1.0)


def _ah(b0=0.5):
    return systems.build("astrom_helmersson", initial_mean=[0.0, b0])


def _belief(y, b, P):
    mean = torch.tensor([[y, b]], dtype=torch.float64)
    cov = torch.tensor([[[1e-6, 0.0], [0.0, P]]], dtype=torch.float64)
    return mean, cov


def test_the_filter_of_astrom_helmersson_is_the_exact_gaussian_posterior_of_b():
    """P⁺ = P/(1 + u²P), b̂⁺ = b̂ + uP(Δy − b̂u)/(1 + u²P) (σ = 1), step after step."""
    system = _ah()
    g = torch.Generator().manual_seed(0)
    mean, cov = _belief(0.3, 0.5, 1.0)
    y, b, P = 0.3, 0.5, 1.0
    for _ in range(20):
        u = float(torch.randn(1, generator=g)) * 2
        y_next = y + 0.9 * u + float(torch.randn(1, generator=g))
        mean, cov = CURRENT.step(system, mean, cov, torch.tensor([[u]], dtype=torch.float64),
                                 torch.tensor([[y_next]], dtype=torch.float64))
        b = b + u * P * (y_next - y - b * u) / (1 + u * u * P)
        P = P / (1 + u * u * P)
        y = y_next
        # Σv = 1e-6 and var(w_b) = 1e-10 are the only departures from the exact posterior
        assert float(mean[0, 1]) == pytest.approx(b, abs=1e-5)
        assert float(cov[0, 1, 1]) == pytest.approx(P, rel=1e-4, abs=1e-9)
        assert float(mean[0, 0]) == pytest.approx(y, abs=1e-5)


def test_the_reference_laws_against_a_step_by_hand():
    system = _ah()
    mean, cov = _belief(1.0, 0.5, 0.25)  # η = 1, β = 1
    ce = dual_laws.CertaintyEquivalentGain(system, AH_COST, limit=10.0)
    assert float(ce(mean, cov)) == pytest.approx(-2.0)  # −ŷ/b̂
    small, _ = _belief(1.0, 0.01, 0.25)
    assert float(ce(small, cov)) == -10.0  # −100, bounded
    assert float(dual_laws.Cautious(system, AH_COST)(mean, cov)) == pytest.approx(
        -0.5 / (0.25 + 0.25))
    size = (0.56 + 1) / (2.2 + 0.08 + 1) + 1.9 / (1.7 + 1)  # |ν| at η = β = 1
    u = float(dual_laws.AstromHelmerssonDual(system, AH_COST)(mean, cov))
    assert u == pytest.approx(-size / 0.5)  # sign of −ηβ; u = ν σ/√P
    # where b̂ = 0 the dual law probes (ν = 0.56/2.2|η| + 1.9/1.7), CE applies its bound
    zero, _ = _belief(2.0, 0.0, 1.0)
    assert float(dual_laws.AstromHelmerssonDual(system, AH_COST)(zero, cov * 4)) == pytest.approx(
        0.56 / 2.2 * 2 + 1.9 / 1.7)
    assert float(ce(zero, cov)) == -10.0


def test_a_law_refuses_a_system_it_does_not_apply_to():
    with pytest.raises(ConfigError, match="policy.dual_ah: .*does not apply to system 'paper'"):
        dual_laws.AstromHelmerssonDual(systems.build("paper"), AH_COST)
    with pytest.raises(ConfigError, match="policy.ce_gain.limit: must be > 0"):
        dual_laws.CertaintyEquivalentGain(_ah(), AH_COST, limit=0.0)


def _ah_dp(horizon, nodes=21, **kw):
    settings = dict(horizon=horizon, eta_max=20.0, beta_max=30.0, eta_nodes=nodes,
                    beta_nodes=nodes, input_max=12.0, inputs=49, quadrature=12, refine=30)
    return belief_dp.AstromHelmerssonDP(_ah(), AH_COST, **{**settings, **kw})


@pytest.mark.slow  # a backward recursion (make test-fast's minute is spent)
def test_the_dp_backup_is_exact_one_step_from_the_end_and_its_transition_is_the_filters():
    dp = _ah_dp(2)
    eta, beta = dp.grid.points
    # V_1 = min_ν (η + βν)² + 1 + ν² = 1 + η²/(1 + β²)
    torch.testing.assert_close(dp.values[1].reshape(-1), 1 + eta ** 2 / (1 + beta ** 2),
                               rtol=1e-6, atol=1e-6)
    # the normalised belief step is the filter's: one eKF step from (ŷ, b̂, P) with
    # y⁺ = ŷ + b̂u + √(1 + u²P) ε lands on η⁺ = η + βν + √(1 + ν²) ε, β⁺ = β√(1 + ν²) + νε
    system = _ah()
    y, b, P, u, e = 0.7, -0.4, 0.3, 1.3, 0.8
    mean, cov = _belief(y, b, P)
    y_next = y + b * u + math.sqrt(1 + u * u * P) * e
    m, c = CURRENT.step(system, mean, cov, torch.tensor([[u]], dtype=torch.float64),
                        torch.tensor([[y_next]], dtype=torch.float64))
    nu, beta0 = u * math.sqrt(P), b / math.sqrt(P)
    assert float(m[0, 0]) == pytest.approx(y + beta0 * nu + math.sqrt(1 + nu * nu) * e, abs=1e-5)
    assert float(m[0, 1] / c[0, 1, 1].sqrt()) == pytest.approx(
        beta0 * math.sqrt(1 + nu * nu) + nu * e, rel=1e-4)


@pytest.mark.slow  # three backward recursions over 15 steps
def test_the_dp_does_not_lose_to_the_dual_law_and_is_worth_one_per_step_when_b_is_known():
    dp = _ah_dp(15)
    eta, beta = dp.grid.points
    law = dual_laws.AstromHelmerssonDual(_ah(), AH_COST)
    V = torch.zeros_like(dp.values[0])
    for _ in range(15):  # the law's own value on the same grid
        nu = law(torch.stack([eta, beta], -1), torch.ones(len(eta), 2, 2, dtype=torch.float64))
        V = dp.q_value(V, eta, beta, nu[:, 0]).reshape(V.shape)
    assert bool((dp.values[-1] <= V + 1e-9).all())
    assert dp.expected_loss(0.0, 0.5) < float(dp.grid.interpolate(
        V, torch.zeros(1, dtype=torch.float64), torch.full((1,), 0.5, dtype=torch.float64))) / 15
    assert dp.expected_loss(0.0, 30.0) == pytest.approx(1.0, abs=0.01)
    # the policy's run: a horizon past the DP's is refused at the step past it
    noise = simulate.seed_noise(_ah(), range(3), 16, truncation=None, x0="prior")
    with pytest.raises(ConfigError, match="policy dp: computed for a horizon of 15"):
        simulate.closed_loop(_ah(), dp, noise, filter=CURRENT, compile=False)


@pytest.mark.parametrize("key,value,match", [
    ("eta_nodes", 8, "policy.dp.eta_nodes: 8 grid nodes are too coarse"),
    ("quadrature", 3, "policy.dp.quadrature: 3 Gauss–Hermite nodes are too few"),
    ("inputs", 5, "policy.dp.inputs: 5 inputs are too few")])
def test_a_dp_grid_too_coarse_to_mean_anything_is_refused_by_its_key(key, value, match):
    with pytest.raises(ConfigError, match=match):
        _ah_dp(2, **{key: value})


def _discounted_riccati(a, b, q, r, gamma):
    P = q
    for _ in range(5000):
        P = q + gamma * a * a * P - (gamma * a * b * P) ** 2 / (r + gamma * b * b * P)
    return P, gamma * a * b * P / (r + gamma * b * b * P)


@pytest.mark.slow  # two value iterations over a 41 × 17 belief grid
@pytest.mark.parametrize("timing", ["current", "predicted"])
def test_the_belief_dp_of_a_scalar_lqg_problem_is_the_riccati_value_and_gain(timing):
    """Separation: the optimum is u = −K x̂ with the (discounted) LQR gain, and the value is
    P x̂² plus a function of Σ, under either timing."""
    a, b, q, r, gamma = 0.9, 1.0, 1.0, 0.5, 0.9
    plant = LinearSystem(A=[[a]], B=[[b]], C=[[1.0]], process_cov=[[0.5]],
                         measurement_cov=[[1.0]], initial_mean=[0.0], initial_cov=[[1.0]])
    cost = Cost(weighting="paper", Q=[[q]], R=[[r]], uncertainty_weight=1.0)
    dp = belief_dp.ScalarBeliefDP(plant, filters.EKF(timing=timing), cost, discount=gamma,
                                  mean_max=8.0, var_min=0.05, var_max=5.0, mean_nodes=41,
                                  var_nodes=17, input_max=6.0, inputs=61, quadrature=10,
                                  refine=20, tol=1e-8, max_iterations=500)
    P, K = _discounted_riccati(a, b, q, r, gamma)
    m = torch.tensor([-2.0, -1.0, 1.0, 2.0], dtype=torch.float64)
    var = torch.full((4,), 0.6, dtype=torch.float64)
    u = dp(m[:, None], var[:, None, None])[:, 0]
    np.testing.assert_allclose((-u / m).numpy(), K, rtol=0.1)
    V = dp.grid.interpolate(dp.value, m, var.log()) - dp.grid.interpolate(
        dp.value, torch.zeros(4, dtype=torch.float64), var.log())
    np.testing.assert_allclose((V / m ** 2).numpy(), P, rtol=0.01)


@pytest.mark.slow  # a closed loop and its metrics (make test-fast's minute is spent)
def test_a_terminal_weight_weighs_the_final_state_in_the_cost_the_metrics_and_the_designs():
    from deepksoc import evaluation, policies

    plant = LinearSystem(A=[[1.0]], B=[[1.0]], C=[[1.0]], process_cov=[[0.1]],
                         measurement_cov=[[1.0]], initial_mean=[1.0], initial_cov=[[1.0]])
    cost = Cost(weighting="paper", Q=[[0.5]], R=[[2.0]], uncertainty_weight=1.0,
                terminal_Q=[[10.0]])
    assert cost.record()["terminal_Q"] == [[10.0]] and Cost.from_record(cost.record()) == cost
    assert "terminal_Q" not in cost.replace(terminal_Q=None).record()  # older records unchanged
    x = torch.tensor([[[1.0], [2.0], [3.0]]], dtype=torch.float64)
    u = torch.tensor([[[1.0], [-1.0]]], dtype=torch.float64)
    assert float(cost.realised(x, u)[0]) == pytest.approx((0.5 * (1 + 4) + 2 * 2 + 10 * 9) / 2)
    # the time-varying gains: the backward Riccati recursion from Q_N, by hand
    fh = policies.FiniteHorizonLQR(plant, cost, horizon=3, on_true_state=False)
    P, gains = 10.0, []
    for _ in range(3):
        K = P / (2.0 + P)
        P = 0.5 + P * (1 - K)
        gains.append(K)
    np.testing.assert_allclose(fh.schedule[:, 0, 0].numpy(), gains[::-1], rtol=1e-12)
    # the metrics' realised cost is the cost's, terminal weight included
    noise = simulate.seed_noise(plant, range(4), 3, truncation=None, x0="prior")
    run = simulate.closed_loop(plant, fh, noise, compile=False)
    metrics = evaluation.metrics.run_metrics(plant, run, cost, fh.objective)
    torch.testing.assert_close(metrics["realised_cost"], cost.realised(run.x, run.u))
    with pytest.raises(ConfigError, match="policy ce_lqr: designed for a horizon of 3 steps"):
        simulate.closed_loop(plant, fh, simulate.seed_noise(plant, range(2), 4, truncation=None,
                                                           x0="prior"), compile=False)
