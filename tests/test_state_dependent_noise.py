"""Measurement noise that depends on the state (System.measurement_cov_at): a system that
declares its constant Σv through the state-dependent path gives the results of the constant
path in every filter, the plant and the particle filter; the light-dark system's Σv(x) reaches
each of them."""

import pytest
import torch

from deepksoc import ekf, filters, pf, simulate, systems, ukf
from deepksoc.errors import ConfigError
from deepksoc.simulate.noise import seed_noise


class ConstantThroughTheStatePath(systems.LinearSystem):
    """The configured linear plant, its constant Σv returned by measurement_cov_at."""

    def measurement_cov_at(self, x, u):
        return self.measurement_cov.expand(x.shape[0], *self.measurement_cov.shape).clone()


def _pair():
    plain = systems.build("linear")
    cfg = {k: getattr(plain, k) for k in ("A", "B", "C", "process_cov", "measurement_cov",
                                          "initial_mean", "initial_cov")}
    return plain, ConstantThroughTheStatePath(**cfg)


def test_the_flag_follows_the_override():
    plain, state_path = _pair()
    assert not plain.state_dependent_noise and state_path.state_dependent_noise
    assert systems.build("light_dark").state_dependent_noise
    assert "state_dependent_noise" not in plain.params()  # older records stay comparable


@pytest.mark.parametrize("filter", ["ekf", "ukf"])
@pytest.mark.parametrize("compile", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_a_constant_sigma_v_gives_identical_results_through_both_paths(filter, compile):
    """The state-dependent path (compiled, or eager) against the constant path run eagerly (the
    compiled constant path is the eager one to rounding: tests/test_simulate.py)."""
    plain, state_path = _pair()
    K = torch.tensor([[0.2, 0.4]], dtype=torch.float64)
    filt = filters.build(filter)
    runs = []
    for sys, mode in ((plain, False), (state_path, compile)):
        noise = seed_noise(sys, range(5), 30, truncation=None, x0="prior")
        runs.append(simulate.closed_loop(sys, lambda m, c: -(m @ K.T), noise, filter=filt,
                                         compile=mode))
    a, b = runs
    # stated tolerance: 1e-12 eager against eager; compiled, the kernels fuse multiply-adds
    tol = 1e-10 if compile else 1e-12
    for field in ("x", "eta", "u", "y"):
        torch.testing.assert_close(getattr(b, field), getattr(a, field), rtol=tol, atol=tol)
    ce = [simulate.rollout(s, a.mean[:, 0], a.cov[:, 0], a.u, filter=filt, compile=mode)
          for s, mode in ((plain, False), (state_path, compile))]
    torch.testing.assert_close(ce[1].eta, ce[0].eta, rtol=tol, atol=tol)
    pa, pb = (pf.bootstrap(s, a.u, a.y, particles=64, seeds=range(5)) for s in (plain, state_path))
    torch.testing.assert_close(pb[0], pa[0], rtol=1e-12, atol=1e-12)


def test_each_filter_reads_sigma_v_where_its_docstring_says():
    sys = systems.build("light_dark")
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(4, 2, generator=g, dtype=torch.float64) + 2.0
    cov = torch.diag_embed(torch.rand(4, 2, generator=g, dtype=torch.float64) + 0.5)
    u = torch.zeros(4, 2, dtype=torch.float64)
    # eKF: S = Σ + Σv(x_{k|k-1}) (H = I)
    _, S = ekf.innovation(sys, mean, cov, u)
    torch.testing.assert_close(S, cov + sys.measurement_cov_at(mean, u))
    # UKF: the sigma-point mean of Σv; the light-dark variance is quadratic in x₁, so with the
    # default points it is the exact Gaussian expectation slope·((light − x̄₁)² + Σ₁₁) + floor
    _, S = ukf.innovation(sys, mean, cov, u, ukf.weights(2, 1.0, 2.0, 0.0))
    expected = sys.slope * ((sys.light - mean[:, 0]) ** 2 + cov[:, 0, 0]) + sys.floor
    torch.testing.assert_close(S - cov, expected[:, None, None] * torch.eye(2, dtype=torch.float64))


def test_the_plant_draws_its_noise_at_the_true_state():
    # far in the dark the measurements scatter with the variance Σv(x) of the true state
    sys = systems.build("light_dark", process_var=1e-8)
    noise = seed_noise(sys, range(400), 3, truncation=None, x0="zero")
    def zero(mean, cov):
        return torch.zeros(mean.shape[0], 2, dtype=mean.dtype)

    run = simulate.closed_loop(sys, zero, noise, compile=False)
    var = float(run.y[:, 0].var(0).mean())  # x = 0: Σv = 0.5·25 + 0.01 per axis
    assert abs(var / 12.51 - 1) < 0.2


def test_noise_drawn_for_another_kind_of_system_is_refused():
    constant = systems.LinearSystem(A=torch.eye(2), B=torch.eye(2), C=torch.eye(2),
                                    process_cov=torch.eye(2), measurement_cov=torch.eye(2))
    noise = seed_noise(constant, range(2), 3, truncation=None, x0="zero")
    with pytest.raises(ConfigError, match="constant measurement noise, 'light_dark' has state-dependent"):
        simulate.closed_loop(systems.build("light_dark"), lambda m, c: torch.zeros(2, 2), noise)
