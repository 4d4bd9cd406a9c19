"""The controllers that take the expectation over the next measurement (deepksoc/policies/
lookahead.py, adp.py): the quadrature, the branches' moments, and the oracles — on a
linear-Gaussian LQG problem both reduce to the LQR gain (certainty equivalence is optimal
there, so no probing), and the fitted value is saved and loaded like a gain."""

import dataclasses
import io
import math

import numpy as np
import pytest
import torch

from deepksoc import costs, filters, info_state, policies, streams, systems
from deepksoc.errors import ConfigError, NonFiniteError
from deepksoc.policies import adp
from deepksoc.policies.lookahead import BeliefValue, Lookahead, NoValue, branches, gauss_hermite

N = 8  # the LQG oracle's horizon


@pytest.mark.parametrize("nodes", [1, 3, 5, 9])
def test_the_gauss_hermite_rule_integrates_the_normal_moments_it_should(nodes):
    """Exact for E ε^k, k ≤ 2·nodes − 1 (odd ones 0), per coordinate of the tensor rule."""
    eps, w = gauss_hermite(nodes, 2)
    assert eps.shape == (nodes * nodes, 2) and math.isclose(float(w.sum()), 1.0, rel_tol=1e-14)
    for k in range(2 * nodes):
        moment = 0.0 if k % 2 else float(np.prod(np.arange(k - 1, 0, -2)))  # (k − 1)!!
        for j in (0, 1):  # rounding: relative to the sum of the terms' sizes
            size = float(eps[:, j].abs() ** k @ w)
            assert float(eps[:, j] ** k @ w) == pytest.approx(moment, rel=1e-12, abs=1e-13 * size)
    if nodes > 1:  # the product rule: the coordinates independent
        assert float((eps[:, 0] ** 2 * eps[:, 1] ** 2) @ w) == pytest.approx(1.0, rel=1e-12)


def _linear(inputs: int = 1):
    system = systems.build("linear")
    if inputs == 2:  # the same plant, a second input on both states
        system = systems.LinearSystem(A=system.A, B=[[1.0, 0.0], [0.3, 1.0]], C=system.C,
                                      process_cov=system.process_cov,
                                      measurement_cov=system.measurement_cov)
    return system, filters.build("ekf", system), costs.build("paper")


def _riccati(system, cost, horizon):
    """P_s (s = 0 … horizon) of the backward recursion from the terminal weight, and the gains
    K_s = (R + BᵀP_sB)⁻¹BᵀP_sA of the step with s steps to go after it."""
    A, B = system.A.double(), system.B.double()
    Q, R = cost.state_weight(2), cost.input_weight(system.input_dim)
    P = [cost.terminal_weight(2)]
    for _ in range(horizon):
        Pn = P[-1]
        K = torch.linalg.solve(R + B.T @ Pn @ B, B.T @ Pn @ A)
        P.append(Q + A.T @ Pn @ (A - B @ K))
    K = [torch.linalg.solve(R + B.T @ p @ B, B.T @ p @ A) for p in P]
    return P, K


class _LQRValue(BeliefValue):
    """The LQG value's u-dependent part, x̂ᵀP_s x̂ + tr(P_sΣ)."""

    def __init__(self, P):
        self.P = P

    def __call__(self, mean, cov, steps):
        P = self.P[min(steps, len(self.P) - 1)]
        return torch.einsum("...i,ij,...j->...", mean, P, mean) + (P * cov).sum((-1, -2))


def _beliefs(system, count, seed):
    g = torch.Generator().manual_seed(seed)
    mean = 2.0 * torch.randn(count, 2, generator=g, dtype=torch.float64)
    L = torch.tril(0.5 * torch.randn(count, 2, 2, generator=g, dtype=torch.float64))
    cov = L @ L.mT + 0.1 * torch.eye(2, dtype=torch.float64)
    return mean, cov


def test_branches_average_to_the_ce_step_and_spread_as_the_belief_transition():
    system, filt, _ = _linear()
    mean, cov = _beliefs(system, 4, 0)
    u = torch.tensor([[0.3], [-1.0], [0.0], [2.0]], dtype=torch.float64)
    eps, w = gauss_hermite(5, 1)
    m, c = branches(filt, system, mean, cov, u, eps)
    t = filt.belief_transition(system, mean, cov, u)
    torch.testing.assert_close((w[None, :, None] * m).sum(1), t.mean, rtol=1e-12, atol=1e-12)
    dev = m - t.mean[:, None]
    torch.testing.assert_close(torch.einsum("k,bki,bkj->bij", w, dev, dev), t.gain @ t.gain.mT,
                               rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(c, t.cov[:, None].expand_as(c), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["ekf", "ukf"])
@pytest.mark.parametrize("plant,timing", [("astrom_helmersson_b05", "current"),
                                          ("astrom_helmersson_b05", "predicted"),
                                          ("light_dark", "predicted")])
def test_the_branches_affine_shortcut_is_the_filters_update_at_every_node(name, plant, timing,
                                                                          monkeypatch):
    """The update p + 1 times and its affine map at the nodes (then, under predicted timing,
    the prediction of every branch) = the measured step at each of the K nodes, to rounding:
    the unknown-gain integrator (one measurement) and light-dark (two, Σv depending on x)."""
    system = systems.build(plant)
    filt = dataclasses.replace(filters.build(name, system), timing=timing)
    n, p = system.state_dim, system.output_dim
    g = torch.Generator().manual_seed(3)
    mean = torch.randn(6, n, generator=g, dtype=torch.float64)
    cov = torch.diag_embed(0.1 + torch.rand(6, n, generator=g, dtype=torch.float64))
    u = torch.randn(6, system.input_dim, generator=g, dtype=torch.float64)
    eps, _ = gauss_hermite(5 if p > 1 else 7, p)
    fast = branches(filt, system, mean, cov, u, eps)
    monkeypatch.setattr(type(filt), "update_affine_in_y", False)
    slow = branches(filt, system, mean, cov, u, eps)
    for a, b in zip(fast, slow, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("depth", [1, 2])
def test_the_lookahead_on_the_lqg_value_is_the_lqr_gain(depth):
    """Linear-Gaussian, quadratic cost, the exact value as the tail: the lookahead's input is
    −K_s x̂ at every belief (the input search's tolerance), and it does not probe."""
    system, filt, cost = _linear()
    P, K = _riccati(system, cost, N)
    policy = Lookahead(system=system, filter=filt, cost=cost, value=_LQRValue(P), depth=depth,
                       nodes=3, input_max=12.0, inputs=41, inner_inputs=21 if depth == 2 else 3,
                       refine=40, inner_refine=40, discount=1.0, horizon=N)
    mean, cov = _beliefs(system, 16 if depth == 1 else 4, 1)
    for k in range(3 if depth == 1 else 1):  # N − k − 1 steps to go after step k
        u = policy(mean, cov)
        expected = -(mean @ K[N - k - 1].T)
        scale = float(policy.input_scale(mean, cov)[0, 0])
        # golden section's bracket after 40 steps: 0.618^40 ≈ 4e-9 of the grid's spacing
        torch.testing.assert_close(u, expected, rtol=0, atol=1e-6 * scale)


def test_an_input_beyond_the_candidates_range_is_found_by_widening_it():
    """The candidates' range is a search's, not a bound: with a grid 24 times narrower than the
    LQG inputs need (input_max 0.5 natural units), the lookahead still returns −K_s x̂ — and
    without the widening it would stop at the grid's edge."""
    system, filt, cost = _linear()
    P, K = _riccati(system, cost, N)
    policy = Lookahead(system=system, filter=filt, cost=cost, value=_LQRValue(P), depth=1,
                       nodes=3, input_max=0.5, inputs=11, inner_inputs=3, refine=40,
                       inner_refine=0, discount=1.0, horizon=N)
    mean, cov = _beliefs(system, 16, 1)
    mean = 20 * mean  # far from where the natural unit was taken
    scale = float(policy.input_scale(mean, cov)[0, 0])
    expected = -(mean @ K[N - 1].T)
    assert float(expected.abs().max()) > 10 * 0.5 * scale  # beyond the grid, by far
    torch.testing.assert_close(policy(mean, cov), expected, rtol=0, atol=1e-6 * float(expected.abs().max()))


def test_adp_on_the_lqg_problem_fits_the_value_that_gives_the_lqr_gain(tmp_path):
    """Fitted value iteration with the quadratic monomials of η (the LQG value is exactly one
    of them) on beliefs of random-input runs: the one-step lookahead on the fit is −K_s x̂ on the
    beliefs its own closed loop visits; saved and loaded by policies.load, the same inputs.
    No spread beliefs: beyond its data a fitted row's monomials are clamped to the data's range
    and the row priced up (row_value's outside term), so backups from beliefs moved past the
    runs' range are no longer quadratic; with spread=1 the gain was off by 1–6% depending on the
    draws (2026-12-24, five exploration seeds; in-sample residuals of rows ≥ 1 up to 24%)."""
    system, filt, cost = _linear()
    _, K = _riccati(system, cost, N)
    lookahead = dict(depth=1, nodes=3, input_max=12.0, inputs=41, inner_inputs=3, refine=30,
                     discount=1.0)
    policy = adp.ADP.from_plant(
        system=system, filter=filt, cost=cost, features="monomials",
        feature_maps={"monomials": adp.Monomials(2)},
        explore={"scales": [1.0, 3.0], "runs": 200, "seed": 7}, rounds=1, spread=0,
        ridge=1e-10, iterations=1, lookahead=lookahead, horizon=N)
    beliefs = adp.visited(system, policy.filter, policy, runs=50, horizon=N, seed=99)
    mean, cov = beliefs[2]
    policy.reset()
    for _ in range(2):  # step 2 of the run: N − 3 steps to go after it
        policy(mean, cov)
    u = policy(mean, cov)
    expected = -(mean @ K[N - 3].T)
    assert float((u - expected).abs().max()) < 0.02 * float(expected.abs().max()) + 1e-3
    path = adp.save(policy, tmp_path / "value.pt")
    # fitted on closed loops' beliefs: the file says which draws their noise came from
    assert torch.load(path, weights_only=True)[streams.META_KEY] == streams.DRAWS
    loaded = policies.load(path, system=system)
    assert isinstance(loaded, adp.ADP)
    loaded.reset()
    for _ in range(2):
        loaded(mean, cov)
    torch.testing.assert_close(loaded(mean, cov), u, rtol=0, atol=0)


class _PricedUncertainty(BeliefValue):
    """V(b) = E y² + κ·P: the next step's loss and a price κ on what is left unknown of b."""

    def __init__(self, kappa):
        self.kappa = kappa

    def __call__(self, mean, cov, steps):
        return mean[..., 0] ** 2 + cov[..., 0, 0] + self.kappa * cov[..., 1, 1]


@pytest.mark.parametrize("kappa", [0.5, 4.0, 9.0])
def test_the_lookahead_probes_exactly_as_much_as_the_value_of_information_pays(kappa):
    """Åström–Helmersson at b̂ = 0, P = 1 (u = 0 a stationary point by symmetry, where a CE
    rollout stops): with the tail E y⁺² + κP⁺ = u² + 1 + κ/(1 + u²), the best input is
    |u| = √(√(κ/(1+R)) − 1) where κ > 1 + R, else 0 — found by the search, either sign."""
    system = systems.build("astrom_helmersson_b00")
    filt = dataclasses.replace(filters.build("ekf", system), timing="current")
    cost = costs.build("astrom_helmersson")
    policy = Lookahead(system=system, filter=filt, cost=cost, value=_PricedUncertainty(kappa),
                       depth=1, nodes=9, input_max=12.0, inputs=41, inner_inputs=3, refine=40,
                       discount=1.0, horizon=None)
    u = float(policy(system.initial_mean[None].double(), system.initial_cov[None].double()))
    R = float(cost.input_weight(1))
    expected = math.sqrt(max(math.sqrt(kappa / (1 + R)) - 1, 0.0))
    # the prior's y_0 and Σv of 1e-6 move the optimum by about as much
    assert abs(abs(u) - expected) < 1e-4 * max(expected, 1.0)


def test_the_fitted_value_file_records_what_it_was_fitted_for(tmp_path):
    system, filt, cost = _linear()
    policy = adp.ADP.from_plant(
        system=system, filter=filt, cost=cost, features="monomials",
        feature_maps={"monomials": adp.Monomials(2)},
        explore={"scales": [1.0], "runs": 20, "seed": 7}, rounds=1, spread=0, ridge=1e-8,
        iterations=1, lookahead=dict(depth=1, nodes=3, input_max=6.0, inputs=11,
                                     inner_inputs=3, refine=0, discount=1.0), horizon=3)
    path = adp.save(policy, tmp_path / "value.pt")
    assert adp.is_fitted_value(path) and not adp.is_fitted_value(tmp_path / "absent.pt")
    blob = torch.load(path, weights_only=True)
    assert blob["system"] == system.params() and blob["cost"] == cost.record()
    assert np.asarray(blob["theta"]).shape[0] == 4  # rows s = 0 … horizon


@pytest.mark.parametrize("second_order, regularisation, compile, inputs", [
    (False, 1e-9, False, 1), (True, 1e-9, False, 1), (True, 1.0, False, 1),  # belief_ilqg_ddp's
    (False, 1e-9, False, 2), (True, 1e-9, False, 2)])  # Q_uu a matrix
def test_belief_ilqg_on_the_lqg_problem_is_the_lqr_gain(second_order, regularisation, compile,
                                                        inputs):
    """Linear-Gaussian, quadratic cost, the plan reaching the run's end: iLQG's first input is
    −K x̂ of the Riccati recursion from the terminal weight (G does not depend on the input
    there, so the spread terms change nothing of the gain; Q_uu is positive there, so no
    regularisation moves the step)."""
    from deepksoc.policies.belief_ilqg import BeliefILQG
    system, filt, cost = _linear(inputs)
    _, K = _riccati(system, cost, N)
    policy = BeliefILQG(system=system, filter=filt, cost=cost, horizon=N, iterations=2,
                        probes=[1.0], regularisation=regularisation, steps=[1.0], run_horizon=N,
                        second_order=second_order, compile=compile)
    mean, cov = _beliefs(system, 8, 2)
    u = policy(mean, cov)
    torch.testing.assert_close(u, -(mean @ K[N - 1].T), rtol=1e-6, atol=1e-8)


def test_the_regularisation_lifts_the_smallest_eigenvalue_to_its_share_of_the_largest():
    """Q_uu + λI, λ the least that puts every eigenvalue at μ·max|eig| or above: a positive
    definite Q_uu well scaled is kept as it is; at μ = 1 one input's negative curvature is
    flipped (|Q_uu|, belief_ilqg_ddp's step)."""
    from deepksoc.policies.belief_ilqg import _positive_definite
    scalars = torch.tensor([[[2.0]], [[-3.0]], [[0.0]]], dtype=torch.float64)
    torch.testing.assert_close(_positive_definite(scalars, 1.0)[:, 0, 0],
                               torch.tensor([2.0, 3.0, 1e-12], dtype=torch.float64))
    torch.testing.assert_close(_positive_definite(scalars, 1e-6)[:2, 0, 0],
                               torch.tensor([2.0, 3e-6], dtype=torch.float64))
    g = torch.Generator().manual_seed(3)
    A = torch.randn(20, 3, 3, generator=g, dtype=torch.float64)
    A = A + A.mT
    for mu in (1e-6, 0.1, 1.0):
        eig, lifted = torch.linalg.eigvalsh(A), torch.linalg.eigvalsh(_positive_definite(A, mu))
        scale = eig.abs().max(-1).values
        assert bool((lifted[:, 0] >= (mu - 1e-12) * scale).all())  # to eigvalsh's rounding
        kept = eig[:, 0] >= mu * scale  # already there: unchanged
        torch.testing.assert_close(lifted[kept], eig[kept])


@pytest.mark.parametrize("timing", ["current", "predicted"])
def test_the_ddp_curvature_is_the_hessian_of_the_value_gradient_times_the_step(timing):
    """DDP's second-order term, the Hessian of V_xᵀg(η, u) by second differences, against
    autograd's Hessian of the same CE step, on Åström–Helmersson's bilinear b̂·u (both
    timings: the update before or after the step)."""
    from deepksoc.policies.belief_ilqg import BeliefILQG
    system = systems.build("astrom_helmersson_b05")
    filt = dataclasses.replace(filters.build("ekf", system), timing=timing)
    policy = BeliefILQG(system=system, filter=filt, cost=costs.build("astrom_helmersson"),
                        horizon=2, iterations=1, probes=[], regularisation=1.0, steps=[1.0],
                        run_horizon=None, second_order=True, compile=False)
    g = torch.Generator().manual_seed(11)
    mean = torch.randn(6, 2, generator=g, dtype=torch.float64)
    cov = torch.diag_embed(torch.rand(6, 2, generator=g, dtype=torch.float64) + 0.2)
    eta = info_state.encode_unchecked(mean, cov)
    u = torch.randn(6, 1, generator=g, dtype=torch.float64)
    Vx = torch.randn(eta.shape, generator=g, dtype=torch.float64)
    H = policy._linearised(torch.cat([eta, u], 1).T, Vx.T)[-1]  # batch last (k, k, B)
    d = policy.d
    for b in range(6):
        phi = lambda z, b=b: (policy._ce_step(z[None, :d], z[None, d:])[0] * Vx[b]).sum()  # noqa: E731
        exact = torch.autograd.functional.hessian(phi, torch.cat([eta[b], u[b]]))
        assert exact[d:, :d].abs().max() > 0.1  # the bilinear term is there to be found
        torch.testing.assert_close(H[..., b], exact, rtol=1e-5, atol=1e-5 * exact.abs().max())


@pytest.mark.parametrize("degree", [1, 2, 3, 4])
def test_monomials_value_is_the_feature_matrix_times_theta(degree):
    """The value without the feature matrix (the top degree as one matrix product; degree ≤ 2
    the quadratic form, its covariance part once per distinct covariance) is φ(b)·θ, inside
    the fit's range and clamped beyond it, on branches that share a covariance or do not."""
    system, _, _ = _linear()
    mean, cov = _beliefs(system, 40, 3)
    features = adp.Monomials(degree)
    features.prepare(mean, cov)
    theta = torch.randn(features(mean[:1], cov[:1]).shape[-1],
                        generator=torch.Generator().manual_seed(degree), dtype=torch.float64)
    wide = 3.0 * mean[:5, None].expand(5, 7, 2) * torch.linspace(0, 1, 7, dtype=torch.float64)[:, None]
    shared = cov[:5, None].expand(5, 7, 2, 2)
    value, outside = features.dot_and_outside(wide, shared, theta)
    torch.testing.assert_close(value, features(wide, shared) @ theta, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(outside, features.outside(wide, shared))
    assert bool((outside > 0).any()) and bool((outside == 0).any())
    own = features.dot_and_outside(wide, shared.contiguous(), theta)  # each its own covariance
    torch.testing.assert_close(own[0], value, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(own[1], outside, rtol=1e-12, atol=1e-12)


@pytest.mark.slow  # compiles the kernels (two per case, and DDP's backward stage)
@pytest.mark.parametrize("problem, filter_name, timing", [
    ("astrom_helmersson_b05", "ekf", "current"), ("unknown_gain", "ukf", "predicted")])
def test_the_fused_belief_steps_are_the_eager_ones_to_rounding(problem, filter_name, timing):
    """belief_ilqg's compiled model (g, G by transitions.spread_eta_step; DDP's CE steps)
    against the eager one it replaces, under both timings (G exact, and G a tangent): the
    same numbers to rounding, on beliefs many standard deviations apart; and its compiled
    backward stage against the recursion written out (one stage: DDP's)."""
    from deepksoc.policies.belief_ilqg import BeliefILQG
    system = systems.build(problem)
    filt = dataclasses.replace(filters.build(filter_name, system), timing=timing)
    policy = BeliefILQG(system=system, filter=filt, cost=costs.build("paper"), horizon=2,
                        iterations=1, probes=[], regularisation=1.0, steps=[1.0],
                        run_horizon=None, second_order=True, compile=True)
    n = system.state_dim
    g = torch.Generator().manual_seed(2)
    mean = 3.0 * torch.randn(300, n, generator=g, dtype=torch.float64)
    factor = torch.randn(300, n, n, generator=g, dtype=torch.float64)
    cov = factor @ factor.mT + 0.1 * torch.eye(n, dtype=torch.float64)
    eta = info_state.encode_unchecked(mean, cov)
    u = torch.randn(300, system.input_dim, generator=g, dtype=torch.float64)
    Vx = torch.randn(eta.shape, generator=g, dtype=torch.float64)
    def model():
        return ((*policy.dynamics(eta, u), policy._ce_step(eta, u)),
                policy._linearised(torch.cat([eta, u], 1).T, Vx.T))

    eager, eager_derivatives = model()
    policy._fused = True
    fused, fused_derivatives = model()
    for a, b in zip(fused, eager, strict=True):
        assert a.shape == b.shape
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9 * float(b.abs().max()))
    assert float(eager[1].abs().max()) > 0.1  # the spread is there to be compared
    # the Jacobians and DDP's Hessian, differences of the same points: rounding over the step
    for a, b in zip(fused_derivatives, eager_derivatives, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5 * float(b.abs().max()))
    if timing == "current":
        etas, us, _ = policy._rollout(eta, u[:, None], terminal=policy.M_end)
        compiled = policy._backward(etas, us, policy.M_end)
        for a, b in zip(compiled, _textbook_backward(policy, etas, us, policy.M_end), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9 * float(b.abs().max()))
        assert policy._stage_kernel is not None  # the stage ran compiled


def test_belief_ilqg_whose_compilation_fails_warns_and_plans_eagerly(monkeypatch):
    """compile='auto' and the compiler failing: a RuntimeWarning, then the eager plan — the
    inputs of compile=False to rounding — whether the filter's kernels fail or the backward stage
    alone (the kernels then run, their dense form standing in for the compiled one);
    compile=True re-raises."""
    from deepksoc.policies import belief_ilqg
    from deepksoc.simulate import kernels
    system = systems.build("astrom_helmersson_b05")
    filt = dataclasses.replace(filters.build("ekf", system), timing="current")
    def build(compile, second_order=True):
        return belief_ilqg.BeliefILQG(
            system=system, filter=filt, cost=costs.build("astrom_helmersson"), horizon=2,
            iterations=1, probes=[1.0], regularisation=1.0 if second_order else 1e-6,
            steps=[1.0], run_horizon=None, second_order=second_order, compile=compile)

    g = torch.Generator().manual_seed(6)
    B = belief_ilqg.AUTO_COMPILE_MIN_BATCH
    mean = torch.randn(B, 2, generator=g, dtype=torch.float64)
    cov = torch.diag_embed(torch.rand(B, 2, generator=g, dtype=torch.float64) + 0.2)
    eager = build(False)(mean, cov)
    def broken(*args, **kwargs):
        raise RuntimeError("no compiler here")
    original = kernels.kernel
    monkeypatch.setattr(kernels, "kernel", lambda system, filt, which, compiled, cache=None:
                        broken if compiled else original(system, filt, which, compiled, cache))
    monkeypatch.setattr(belief_ilqg.torch, "compile", lambda fn, **kwargs: broken)
    with pytest.warns(RuntimeWarning, match="no compiler here"):
        fallen = build("auto")(mean, cov)
    # the first step's fallback is the kernels' dense form, not dynamics' own code: rounding
    torch.testing.assert_close(fallen, eager, rtol=1e-7, atol=1e-9)
    with pytest.raises(RuntimeError, match="no compiler here"):
        build(True)(mean, cov)
    monkeypatch.setattr(kernels, "kernel", lambda system, filt, which, compiled, cache=None:
                        original(system, filt, which, False, cache))
    policy = build("auto", second_order=False)
    with pytest.warns(RuntimeWarning, match="no compiler here.*backward pass eagerly"):
        stage_fallen = policy(mean, cov)
    assert not policy._fused
    torch.testing.assert_close(stage_fallen, build(False, second_order=False)(mean, cov),
                               rtol=1e-7, atol=1e-9)


def _textbook_backward(policy, etas, us, terminal):
    """The belief-iLQG backward pass as the equations read (batch first, one einsum a term),
    on the policy's own derivatives: the oracle of its batch-last algebra."""
    from deepksoc.policies.belief_ilqg import _positive_definite
    B, T, m = us.shape
    d = policy.d
    Vx, Vxx = 2.0 * (etas[:, -1] @ terminal), (2.0 * terminal).expand(B, d, d)
    ks, Ks, spread = [None] * T, [None] * T, torch.zeros(B, dtype=etas.dtype)
    for j in reversed(range(T)):
        eta, u = etas[:, j], us[:, j]
        _, dg, G, dG, *H = policy._linearised(torch.cat([eta, u], 1).T,
                                              Vx.T if policy.second_order else None)
        dg, G, dG = dg.permute(2, 0, 1), G.permute(2, 0, 1), dG.permute(3, 0, 1, 2)
        gx, gu, Gx, Gu = dg[..., :d], dg[..., d:], dG[..., :d], dG[..., d:]
        VG = Vxx @ G
        spread = spread + 0.5 * torch.einsum("bdp,bdp->b", G, VG)
        Qx = 2.0 * eta @ policy.M + torch.einsum("bdi,bd->bi", gx, Vx) \
            + torch.einsum("bdp,bdpi->bi", VG, Gx)
        Qu = 2.0 * u @ policy.R + torch.einsum("bdi,bd->bi", gu, Vx) \
            + torch.einsum("bdp,bdpi->bi", VG, Gu)
        def curvature(a, b, ga, gb, V=Vxx):
            return torch.einsum("bdi,bde,bej->bij", ga, V, gb) \
                + torch.einsum("bdpi,bde,bepj->bij", a, V, b)
        Qxx = 2.0 * policy.M + curvature(Gx, Gx, gx, gx)
        Quu = 2.0 * policy.R + curvature(Gu, Gu, gu, gu)
        Qux = curvature(Gu, Gx, gu, gx)
        if policy.second_order:
            Hb = H[0].permute(2, 0, 1)
            Qxx, Quu, Qux = Qxx + Hb[:, :d, :d], Quu + Hb[:, d:, d:], Qux + Hb[:, d:, :d]
        Quu = 0.5 * (Quu + Quu.mT)
        lifted = _positive_definite(Quu, policy.mu)
        k = -torch.linalg.solve(lifted, Qu[..., None])[..., 0]
        K = -torch.linalg.solve(lifted, Qux)
        ks[j], Ks[j] = k, K
        Vx = Qx + torch.einsum("bui,buv,bv->bi", K, Quu, k) + torch.einsum("bui,bu->bi", K, Qu) \
            + torch.einsum("bui,bu->bi", Qux, k)
        Vxx = Qxx + K.mT @ Quu @ K + K.mT @ Qux + Qux.mT @ K
        Vxx = 0.5 * (Vxx + Vxx.mT)
    return torch.stack(ks, 1), torch.stack(Ks, 1), spread


@pytest.mark.parametrize("second_order, regularisation, horizon", [(False, 1e-6, 3), (True, 1.0, 1)])
def test_the_backward_pass_is_the_textbook_recursion(second_order, regularisation, horizon):
    """belief_ilqg's batch-last backward pass (the products of its small matrices as sums of
    rows) against the recursion written out term by term, on Åström–Helmersson's beliefs,
    where G moves with the input and Q_ux is no symmetric product. DDP's on one stage: its
    Hessian of V_xᵀg is a second difference, whose rounding (of a V_x that differs in its last
    bit) the flipped Q_uu of later stages amplifies."""
    from deepksoc.policies.belief_ilqg import BeliefILQG
    system = systems.build("astrom_helmersson_b05")
    filt = dataclasses.replace(filters.build("ekf", system), timing="current")
    policy = BeliefILQG(system=system, filter=filt, cost=costs.build("astrom_helmersson"),
                        horizon=horizon, iterations=1, probes=[], regularisation=regularisation,
                        steps=[1.0], run_horizon=None, second_order=second_order, compile=False)
    g = torch.Generator().manual_seed(4)
    mean = torch.randn(6, 2, generator=g, dtype=torch.float64)
    cov = torch.diag_embed(torch.rand(6, 2, generator=g, dtype=torch.float64) + 0.2)
    plan = torch.randn(6, horizon, 1, generator=g, dtype=torch.float64)
    terminal = policy.M_end
    etas, us, _ = policy._rollout(info_state.encode_unchecked(mean, cov), plan, terminal=terminal)
    ours, textbook = policy._backward(etas, us, terminal), _textbook_backward(policy, etas, us,
                                                                              terminal)
    for a, b in zip(ours, textbook, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    assert float(ours[1].abs().max()) > 0.1 and float(ours[2].abs().max()) > 0.01


def test_belief_ilqg_plans_each_trajectory_as_if_it_were_alone():
    """The plan runs its later iterations on the trajectories still improving only: a
    trajectory's input does not depend on the batch it is planned in."""
    from deepksoc.policies.belief_ilqg import BeliefILQG
    system = systems.build("astrom_helmersson_b05")
    filt = dataclasses.replace(filters.build("ekf", system), timing="current")
    cost = costs.build("astrom_helmersson")
    policy = BeliefILQG(system=system, filter=filt, cost=cost, horizon=4, iterations=3,
                        probes=[1.0], regularisation=1e-6, steps=[1.0, 0.3], run_horizon=None,
                        second_order=False, compile=False)
    g = torch.Generator().manual_seed(5)  # beliefs whose line searches end at different steps
    mean = torch.randn(8, 2, generator=g, dtype=torch.float64)
    cov = torch.diag_embed(torch.rand(8, 2, generator=g, dtype=torch.float64) + 0.1)
    def first_input(mean, cov):
        policy.reset()  # no warm start from another call's plan
        return policy(mean, cov)

    batch = first_input(mean, cov)
    alone = torch.cat([first_input(mean[i:i + 1], cov[i:i + 1]) for i in range(8)])
    torch.testing.assert_close(batch, alone, rtol=1e-9, atol=1e-9)
    assert float(batch.abs().max()) > 0.1


def test_the_greedy_explorer_keeps_an_unstable_plants_beliefs_where_controllers_go():
    """The unknown pole and gain (a up to ≈ 2 a priori): random inputs alone let ŷ grow past
    any controller's reach; added to the one-step lookahead on the stage cost, the visited
    beliefs stay within a few σ (the noise's) of the origin, and fewer runs diverge."""
    system = systems.build("astrom_helmersson_ab")
    filt = dataclasses.replace(filters.build("ekf", system), timing="current")
    cost = costs.build("astrom_helmersson_ab")
    look = Lookahead(system=system, filter=filt, cost=cost, value=NoValue(), depth=1, nodes=5,
                     input_max=12.0, inputs=21, inner_inputs=3, refine=4, discount=1.0,
                     horizon=None)
    kept, tail = {}, {}
    for around in ("zero", "greedy"):
        beliefs = adp.visited(system, filt, adp.Explorer(look, 1.0, 3, around), runs=40,
                              horizon=50, seed=11)
        y = beliefs[-1][0][:, 0].abs()
        kept[around], tail[around] = len(y), float(y.quantile(0.9))
    # the runs past the divergence bound are dropped; of the rest, the tail
    assert kept["greedy"] > kept["zero"] and tail["greedy"] < 10.0 < tail["zero"]


@pytest.mark.parametrize("coordinates", [
    [{"mean": 0, "top": 3.0, "nodes": 6}],
    [{"mean": 0, "top": 3.0, "nodes": 7, "fold": True}, {"mean": 1, "over_std": 1, "top": 4.0,
                                                          "nodes": 5}],
    [{"mean": 0, "top": 2.0, "nodes": 4}, {"std": 1, "top": 2.0, "nodes": 3, "spacing": "linear"},
     {"mean": 1, "top": 1.0, "nodes": 5, "fold": True}],
    [{"std": 1, "top": 2.0, "nodes": 4}]])
def test_the_grids_normal_equations_and_value_are_its_feature_matrixs(coordinates):
    """The hat basis summed corner by corner (ΦᵀΦ, Φᵀy and φ(b)·θ, never the B × F matrix)
    is the dense feature matrix's, beliefs beyond the grid (clamped) among them; the fit's
    sparse least squares is the dense one's (its penalty, the second differences, too)."""
    system, _, _ = _linear()
    mean, cov = _beliefs(system, 60, 3)
    mean = 2.5 * mean  # some past the grid's ends
    grid = adp.BeliefGrid(coordinates)
    grid.prepare(mean, cov)
    g = torch.Generator().manual_seed(len(coordinates))
    phi = grid(mean, cov)
    target = torch.randn(len(mean), generator=g, dtype=torch.float64)
    theta = torch.randn(phi.shape[-1], generator=g, dtype=torch.float64)
    gram, moment = grid.normal_equations(mean, cov, target)
    torch.testing.assert_close(torch.from_numpy(gram.toarray()), phi.T @ phi, rtol=1e-12,
                               atol=1e-12)
    torch.testing.assert_close(moment, phi.T @ target, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(grid.dot(mean, cov, theta), phi @ theta, rtol=1e-12, atol=1e-12)
    assert bool((phi.sum(-1) - 1).abs().max() < 1e-12)  # a partition of unity: no belief lost
    # a lookahead's branches: the means spread, one covariance shared (broadcast) by each's
    wide = mean[:6, None] * torch.linspace(0.5, 3.0, 5, dtype=torch.float64)[:, None]
    wider = torch.tensor([1.0, 1.0, 1.0, 9.0, 9.0, 9.0], dtype=torch.float64)[:, None, None]
    shared = (wider * cov[:6])[:, None].expand(6, 5, 2, 2)
    value, outside = grid.dot_and_outside(wide, shared, theta)
    assert value.shape == outside.shape == (6, 5)
    torch.testing.assert_close(value, grid(wide, shared.contiguous()) @ theta, rtol=1e-12,
                               atol=1e-12)
    beyond = sum((((lo - q).clamp_min(0) + (q - hi).clamp_min(0)) / (hi - lo)) ** 2
                 for q, (lo, hi) in zip(grid._coordinates(wide, shared.contiguous()), grid.ranges,
                                        strict=True))
    assert bool((beyond > 0).any()) and bool((beyond == 0).any())
    torch.testing.assert_close(outside, beyond, rtol=1e-12, atol=0.0)
    penalty = torch.from_numpy(grid.penalty().toarray())
    sizes = [len(axis) for _, _, axis in grid.coords]
    line = torch.linspace(0, 1, sizes[0], dtype=torch.float64)  # affine along the first axis
    affine = line.repeat_interleave(math.prod(sizes[1:]))
    assert float(affine @ penalty @ affine) < 1e-12 and bool((penalty.diagonal() > 0).all())
    dense = torch.linalg.solve(phi.T @ phi + 1e-2 * len(phi) * penalty
                               + 1e-12 * torch.eye(len(penalty), dtype=torch.float64),
                               phi.T @ target)
    torch.testing.assert_close(adp._solve(grid, mean, cov, target, 1e-2, grid.penalty()), dense,
                               rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("axis", [
    adp._sinh_axis(-4.0, 4.0, 81), adp._sinh_axis(0.5, 3.0, 6),
    torch.tensor([-1.0, -0.3, 0.0, 0.01, 2.0, 7.5], dtype=torch.float64),
    torch.tensor([0.0, 1e-9, 1.0], dtype=torch.float64),  # bins too many: the binary search
    # nodes on the bins' edges (the least gap twice a bin): rounding misreads the bin next to one
    -1.9384571313858032 + 0.5636524653434754 * torch.tensor(
        [0.0, 2.0, 4.0, 6.0, 8.0, 12.0, 16.0, 20.0, 24.0], dtype=torch.float64)],
    ids=["sinh", "sinh one-sided", "uneven", "nodes far closer than the axis is long",
         "nodes on the bins' edges"])
def test_a_grid_finds_each_coordinates_cell_as_a_binary_search_does(axis):
    """The cell of every coordinate — at the nodes, just either side of each, between them,
    at and beyond the ends — is the one with axis[i] ≤ q < axis[i + 1] (the last cell at the
    top), its fraction the way across it; a NaN stays NaN."""
    grid = adp.BeliefGrid([{"mean": 0, "top": 1.0, "nodes": 2}])
    g = torch.Generator().manual_seed(len(axis))
    below, above = [axis], [axis]
    for _ in range(3):  # a node and the three floats either side of it
        below.append(torch.nextafter(below[-1], below[-1] - 1))
        above.append(torch.nextafter(above[-1], above[-1] + 1))
    near = torch.cat(below + above)
    q = torch.cat([near, 0.5 * (axis[1:] + axis[:-1]), axis[0] - 1.0 + torch.zeros(1),
                   axis[-1] + 1.0 + torch.zeros(1),
                   axis[0] + (axis[-1] - axis[0]) * torch.rand(2000, generator=g, dtype=torch.float64),
                   torch.tensor([float("nan")], dtype=torch.float64)])
    i, s = grid._cell(q, axis)
    inside = q.clamp(axis[0], axis[-1])
    expected = (torch.searchsorted(axis, inside, right=True) - 1).clamp(0, len(axis) - 2)
    assert torch.equal(i[:-1], expected[:-1])
    fraction = (inside - axis[expected]) / (axis[expected + 1] - axis[expected])
    eps = torch.finfo(torch.float64).eps  # the same correctly rounded ops: within an ulp or two
    torch.testing.assert_close(s[:-1], fraction[:-1], rtol=2 * eps, atol=2 * eps)
    assert bool(((s[:-1] >= 0) & (s[:-1] <= 1)).all()) and bool(s[-1].isnan())


def test_a_linear_grid_coordinate_is_evenly_spaced_from_bottom_to_top():
    grid = adp.BeliefGrid([{"mean": 1, "bottom": 0.25, "top": 1.75, "nodes": 7,
                            "spacing": "linear"}])
    _, _, axis = grid.coords[0]
    torch.testing.assert_close(axis, torch.linspace(0.25, 1.75, 7, dtype=torch.float64))



def _varied_beliefs(count, seed, stds=(1.0, 1.0)):
    """Beliefs whose i-th standard deviation spans stds[i] times its least (correlated)."""
    g = torch.Generator().manual_seed(seed)
    mean = 2.0 * torch.randn(count, 2, generator=g, dtype=torch.float64)
    s = torch.stack([1.0 + (r - 1.0) * torch.rand(count, generator=g, dtype=torch.float64)
                     for r in stds], -1)
    corr = torch.tensor([[1.0, 0.3], [0.3, 1.0]], dtype=torch.float64)
    return mean, s[:, :, None] * corr * s[:, None, :]



def test_a_grids_spread_beliefs_lie_inside_the_fits_ranges():
    """BeliefGrid.spread draws every grid coordinate over the fit's range, a mean over a standard
    deviation that the same draw rescales among them (the standard deviation first)."""
    mean, cov = _varied_beliefs(300, 7, stds=(1.0, 4.0))
    grid = adp.BeliefGrid([{"mean": 1, "over_std": 1, "top": 5.0, "nodes": 5},
                           {"std": 1, "top": 4.0, "nodes": 3, "spacing": "linear"}])
    grid.prepare(mean, cov)
    m, c = grid.spread(mean, cov, torch.Generator().manual_seed(0))
    for (what, _, _), (lo, hi) in zip(grid.coords, grid.ranges, strict=True):
        q = grid._coordinate(what, m, c)
        assert lo - 1e-9 <= float(q.min()) and float(q.max()) <= hi + 1e-9, (what, lo, hi)

def _standardised(**changes):
    """A StandardisedGrid of a test's own settings (small where the test says)."""
    return adp.StandardisedGrid(**{"nodes": 81, "stds": False, "std_nodes": 5, "vary": 2.0,
                                   "spacing": "sinh", "max_features": 200_000, **changes})


def _prepared(grid, mean, cov):
    grid.prepare(mean, cov)
    return grid


def test_a_standardised_grid_is_found_in_the_beliefs_and_blind_to_their_units():
    """StandardisedGrid's axes span each x̂_i/√Σ_ii over the fit's beliefs: symmetric about 0 and
    densest there (sinh), or at its quantiles from its least to its largest; with ``stds`` a
    standard deviation gets one only where it varies by more than ``vary``; a change of a
    coordinate's unit (x_i → c·x_i) changes no feature; inside the data an affine function of
    the grid's coordinates is reproduced exactly (the hat basis's linear precision); and what it
    learnt, saved and loaded as a value file's state, gives the same features."""
    mean, cov = _varied_beliefs(400, 5, stds=(1.5, 4.0))
    assert len(_prepared(_standardised(nodes=9), mean, cov).coords) == 2  # no stds
    still = mean.clone()
    still[:, 0] = 0.5 * torch.diagonal(cov, dim1=-2, dim2=-1)[:, 0].sqrt()  # z_0 never moves
    assert [w for w, _, _ in _prepared(_standardised(nodes=9), still, cov).coords] == [
        {"mean": 1, "over_std": 1}]
    negative = _prepared(_standardised(nodes=9), -mean.abs() - 0.1, cov).coords[0][2]
    assert float(negative[-1]) < 0 and bool((negative.diff()[1:] < negative.diff()[:-1]).all())
    z = mean / torch.diagonal(cov, dim1=-2, dim2=-1).sqrt()
    for i, (_, _, axis) in enumerate(_prepared(_standardised(nodes=9), mean, cov).coords):
        top = float(z[:, i].abs().max())  # sinh: symmetric about 0, densest there
        assert float(axis[0]) == -top and float(axis[-1]) == top and float(axis[4]) == 0.0
        gaps = axis[4:].diff()
        assert bool((gaps[1:] > gaps[:-1]).all())
    grid = _standardised(nodes=9, stds=True, std_nodes=4, spacing="quantile")
    grid.prepare(mean, cov)
    assert [w for w, _, _ in grid.coords] == [{"mean": 0, "over_std": 0},
                                              {"mean": 1, "over_std": 1}, {"std": 1}]
    for i in range(2):
        axis = grid.coords[i][2]
        assert len(axis) == 9 and float(axis[0]) == float(z[:, i].min()) \
            and float(axis[-1]) == float(z[:, i].max())
        assert abs(float((z[:, i] <= axis[4]).double().mean()) - 0.5) < 0.01  # the median
    s1 = cov[:, 1, 1].sqrt()
    torch.testing.assert_close(grid.coords[2][2], torch.linspace(float(s1.min()), float(s1.max()),
                                                                 4, dtype=torch.float64))
    c = torch.tensor([1e3, 1e-2], dtype=torch.float64)  # other units
    other = _standardised(nodes=9, stds=True, std_nodes=4, spacing="quantile")
    other.prepare(mean * c, c[:, None] * cov * c)
    axes = [a for _, _, a in grid.coords]
    torch.testing.assert_close(other(mean * c, c[:, None] * cov * c), grid(mean, cov),
                               rtol=0, atol=1e-9)
    nodes = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    affine = torch.tensor([0.7, -1.3, 2.0], dtype=torch.float64)
    theta = nodes @ affine + 0.4
    exact = z @ affine[:2] + s1 * affine[2] + 0.4
    torch.testing.assert_close(grid.dot(mean, cov, theta), exact, rtol=1e-10, atol=1e-10)
    buffer = io.BytesIO()
    torch.save(grid.state(), buffer)
    loaded = adp.StandardisedGrid(**grid.arguments)
    loaded.load_state(torch.load(io.BytesIO(buffer.getvalue()), weights_only=True))
    torch.testing.assert_close(loaded(mean, cov), grid(mean, cov), rtol=0, atol=0)


def test_a_standardised_grid_refuses_what_it_cannot_grid():
    mean, cov = _varied_beliefs(200, 6)
    known = cov.clone()
    known[3, 1, :] = known[3, :, 1] = 0.0
    with pytest.raises(ConfigError, match=r"belief coordinate 1's variance is 0 in 1 of the fit's 200"):
        _standardised().prepare(mean, known)
    with pytest.raises(ConfigError, match=r"the grid has 6561 nodes \(x̂_0/√Σ_00 81, x̂_1/√Σ_11 81\), "
                                          r"more than max_features = 1000"):
        _standardised(max_features=1000).prepare(mean, cov)
    lost = mean.clone()
    lost[7, 1] = float("nan")  # its axis must not silently go (a NaN's min and max are NaN)
    with pytest.raises(NonFiniteError, match=r"belief 7 of the fit's 200 has a non-finite mean "
                                             r"or variance in coordinate 1"):
        _standardised().prepare(lost, cov)
    with pytest.raises(ConfigError, match=r"no mean over its standard deviation moves"):
        _standardised().prepare(mean[:1].expand(5, 2), cov[:1].expand(5, 2, 2))
    with pytest.raises(ConfigError, match=r"policy.adp.features.spacing: 'log' is none of quantile, sinh"):
        _standardised(spacing="log")


class _Valued(adp.Monomials):
    """Monomials whose value is ``value`` wherever it is asked: every backup of row 1 is it."""

    def __init__(self, value):
        super().__init__(2)
        self.value = value

    def dot_and_outside(self, mean, cov, theta):
        value, outside = super().dot_and_outside(mean, cov, theta)
        return torch.full_like(value, self.value), outside


def _small_fit(features, spread):
    system, filt, cost = _linear()
    return adp.ADP.from_plant(
        system=system, filter=filt, cost=cost, features="f", feature_maps={"f": features},
        explore={"scales": [1.0], "runs": 20, "seed": 7}, rounds=1, spread=spread, ridge=1e-8,
        iterations=1, lookahead=dict(depth=1, nodes=3, input_max=6.0, inputs=11,
                                     inner_inputs=3, refine=0, discount=1.0), horizon=6)


@pytest.mark.parametrize("value, message", [
    (float("nan"), r"policy.adp: no backup of row 1 of 6 is finite \(20 beliefs\)"),
    (1e308, r"policy.adp: row 1 of 6's θ is not finite \(features _Valued, 20 finite targets\)")])
def test_a_fit_that_diverges_stops_at_the_row_and_says_so(value, message):
    """A fit that diverged stops there, naming the row, not a value file of NaN rows (whose
    lookahead would take the first candidate everywhere)."""
    with pytest.raises(NonFiniteError, match=message):
        _small_fit(_Valued(value), spread=0)


def test_a_lifted_value_at_another_weight_is_the_design_at_that_weight(artefacts, tmp_path):
    """LiftedValue(model, gain, uncertainty_weight=w) is the value of the gain designed at w (the
    benchmark's lookahead takes its SOC-LQR row's tuned w so), and not the file's own."""
    from deepksoc.pipeline import compose, steps
    from deepksoc.policies.lookahead import LiftedValue

    at_4 = tmp_path / "dmd-w4.gain.pt"
    steps.design_gain(compose("design", [f"model_path={artefacts.dmd}", f"out={at_4}",
                                         "cost.uncertainty_weight=4.0", "design.check.horizon=5",
                                         "design.check.beliefs=4"]))
    moved = LiftedValue(str(artefacts.dmd), uncertainty_weight=4.0).P
    torch.testing.assert_close(moved, LiftedValue(str(artefacts.dmd), str(at_4)).P)
    assert not torch.allclose(moved, LiftedValue(str(artefacts.dmd)).P)
