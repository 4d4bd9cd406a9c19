"""The light-dark and unknown-gain systems: Jacobians, a CE rollout, a closed loop with each
filter, and the unknown-gain eKF as the exact Kalman filter for a known input sequence."""

import numpy as np
import pytest
import torch
from conftest import paper_cost

from deepksoc import design, filters, policies, simulate, systems
from deepksoc.errors import ConfigError
from deepksoc.simulate.noise import seed_noise
from deepksoc.systems.base import System, _batched_jacobian

EKF = filters.build("ekf")

NEW = ["light_dark", "unknown_gain"]


@pytest.mark.parametrize("name", NEW)
def test_analytic_jacobians_and_coordinate_forms_equal_autodiff_and_f(name):
    sys = systems.build(name)
    g = torch.Generator().manual_seed(0)
    x = 2.0 * torch.randn(32, sys.state_dim, generator=g, dtype=torch.float64)
    u = torch.randn(32, sys.input_dim, generator=g, dtype=torch.float64)
    torch.testing.assert_close(sys.jac_f(x, u), _batched_jacobian(sys.f, x, u))
    torch.testing.assert_close(sys.jac_h(x, u), _batched_jacobian(sys.h, x, u))
    torch.testing.assert_close(sys.jac_f_u(x, u), System.jac_f_u(sys, x, u))
    rows = list(x.unbind(-1))
    torch.testing.assert_close(torch.stack(sys.f_rows(rows, u), -1), sys.f(x, u))
    torch.testing.assert_close(torch.stack(sys.h_rows(rows, u), -1), sys.h(x, u))


@pytest.mark.parametrize("name", NEW)
@pytest.mark.parametrize("filter", ["ekf", "ukf"])
def test_ce_rollout_and_closed_loop_run_with_each_filter(name, filter):
    sys = systems.build(name)
    B, T = 6, 40
    g = torch.Generator().manual_seed(1)
    u = 0.3 * torch.randn(B, T, sys.input_dim, generator=g, dtype=torch.float64)
    mean0 = sys.initial_mean.expand(B, -1)
    cov0 = sys.initial_cov.expand(B, -1, -1)
    ce = simulate.rollout(sys, mean0, cov0, u, filter=filters.build(filter), compile=False)
    assert torch.isfinite(ce.eta).all()
    # CE mode: the mean follows f alone
    torch.testing.assert_close(ce.eta[:, 1, : sys.state_dim], sys.f(mean0, u[:, 0]))
    policy = policies.CELQR(design.ce_gain(sys, paper_cost()).K, paper_cost())
    noise = seed_noise(sys, range(B), T, truncation=None, x0="prior")
    run = simulate.closed_loop(sys, policy, noise, filter=filters.build(filter), compile=False)
    assert (run.diverged < 0).all() and torch.isfinite(run.eta).all()


def test_light_dark_measurements_are_sharp_only_near_the_light():
    sys = systems.build("light_dark")
    x = torch.tensor([[5.0, 0.0], [0.0, 0.0], [4.0, 3.0]], dtype=torch.float64)
    torch.testing.assert_close(sys.measurement_var(x), torch.tensor([0.01, 12.51, 0.51],
                                                                      dtype=torch.float64))
    assert sys.informative(x).tolist() == [True, False, True]
    with pytest.raises(ConfigError, match="floor must be > 0"):
        systems.build("light_dark", floor=0.0)


def test_light_dark_ce_covariance_shrinks_faster_at_the_light():
    sys = systems.build("light_dark")
    cov0 = torch.eye(2, dtype=torch.float64).expand(2, 2, 2)
    mean0 = torch.tensor([[5.0, 0.0], [0.0, 0.0]], dtype=torch.float64)
    out = simulate.rollout(sys, mean0, cov0, torch.zeros(2, 5, 2, dtype=torch.float64), compile=False)
    trace = out.eta[:, -1, 2] ** 2  # L₁₁² = Σ₁₁ (diagonal Σ)
    assert trace[0] < 0.05 < 0.5 < trace[1]


@pytest.mark.parametrize("step", [filters.build("ekf").step, filters.build("ukf").step], ids=["eKF", "UKF"])
def test_the_unknown_gain_filters_are_the_exact_kalman_filter_for_known_inputs(step):
    """Once u is fixed, x⁺ = x + b·u is linear in (x, b): a time-varying Kalman filter with
    A_k = [[1, u_k], [0, 1]], C = [1, 0], written out by hand, is what the eKF computes, and the
    UKF too (its transforms are exact for maps linear in the state)."""
    sys = systems.build("unknown_gain")
    g = torch.Generator().manual_seed(2)
    T = 30
    us = torch.randn(T, 1, generator=g, dtype=torch.float64)
    ys = torch.randn(T, 1, generator=g, dtype=torch.float64)
    mean, cov = sys.initial_mean[None], sys.initial_cov[None]
    x, P = sys.initial_mean.numpy().copy(), sys.initial_cov.numpy().copy()
    W, V, C = sys.process_cov.numpy(), sys.measurement_cov.numpy(), np.array([[1.0, 0.0]])
    for k in range(T):
        mean, cov = step(sys, mean, cov, us[k : k + 1], ys[k : k + 1])
        S = C @ P @ C.T + V
        K = P @ C.T / S
        x = x + (K * (ys[k].numpy() - C @ x)).ravel()
        P = (np.eye(2) - K @ C) @ P
        A = np.array([[1.0, float(us[k, 0])], [0.0, 1.0]])
        x, P = A @ x, A @ P @ A.T + W
        np.testing.assert_allclose(mean[0].numpy(), x, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(cov[0].numpy(), P, rtol=1e-10, atol=1e-12)


def test_the_unknown_gain_input_enters_the_covariance_dynamics():
    # Proposition 2 does not hold: the same η under different u has different Σ⁺
    sys = systems.build("unknown_gain")
    mean, cov = sys.initial_mean.expand(2, 2), sys.initial_cov.expand(2, 2, 2)
    u = torch.tensor([[0.0], [1.0]], dtype=torch.float64)
    _, cov_next = EKF.step(sys, mean, cov, u)
    assert float((cov_next[0] - cov_next[1]).abs().max()) > 0.1
