"""deepksoc.ukf: the exact Kalman filter on linear systems, the unscented transform against its
definition and Monte Carlo, the certainty-equivalence step, and its refusals."""

import pytest
import torch
from conftest import random_linear
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from kalman_reference import assert_final_step_is_kalman, random_filter_problem

from deepksoc import _linalg, filters, ukf
from deepksoc.errors import ConfigError, CovarianceError, FilterDivergenceError, ShapeError
from deepksoc.systems import LinearSystem, System

UKF = filters.build("ukf")  # conf/filter/ukf.yaml

PARAMS = st.sampled_from([(1.0, 2.0, 0.0), (0.5, 2.0, 1.0), (1e-1, 2.0, 3.0), (2.0, 0.0, 0.0)])


def _wm(w):
    return torch.tensor(w.wm, dtype=torch.float64)


def _wc(w):
    return torch.tensor(w.wc, dtype=torch.float64)


def _np(t):
    return t.detach().numpy()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 5), m=st.integers(1, 2), p=st.integers(1, 3),
       radius=st.floats(0.3, 1.5), T=st.integers(1, 15), params=PARAMS)
def test_ukf_equals_kalman_filter_on_random_linear_systems(seed, n, m, p, radius, T, params):
    alpha, beta, kappa = params
    sys = random_linear(seed % 100_000, n=n, m=m, p=p, radius=radius)
    filt = filters.UKF(alpha=alpha, beta=beta, kappa=kappa)
    try:
        filt.check(sys)
        valid = True
    except ConfigError:  # no sigma points or a negative centre weight for this n (tested below)
        valid = False
    assume(valid)
    problem = random_filter_problem(sys, seed, T)
    mean, cov, us, ys = problem
    for k in range(T):
        mean, cov = filt.step(sys, mean, cov, us[:, k], ys[:, k])
    assert_final_step_is_kalman(sys, problem, mean, cov, rtol=1e-7)


def _transform(fn, mean, cov, params=(1.0, 2.0, 0.0)):
    w = ukf.weights(mean.shape[-1], *params)
    pts = ukf.sigma_points(mean, cov, w.spread)
    vals = fn(pts.reshape(-1, mean.shape[-1])).reshape(pts.shape[0], pts.shape[1], -1)
    mu = torch.einsum("p,bpq->bq", _wm(w), vals)
    d = vals - mu[:, None]
    return mu, torch.einsum("p,bpi,bpj->bij", _wc(w), d, d)


def test_the_unscented_transform_is_exact_for_a_linear_map():
    g = torch.Generator().manual_seed(0)
    A = torch.randn(2, 4, generator=g, dtype=torch.float64)
    c = torch.randn(2, dtype=torch.float64, generator=g)
    mean = torch.randn(3, 4, generator=g, dtype=torch.float64)
    L = torch.tril(torch.randn(3, 4, 4, generator=g, dtype=torch.float64)) + 2 * torch.eye(4)
    cov = L @ L.transpose(-1, -2)
    for params in ((1.0, 2.0, 0.0), (0.5, 2.0, 1.0)):
        mu, S = _transform(lambda x: x @ A.T + c, mean, cov, params)
        torch.testing.assert_close(mu, mean @ A.T + c, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(S, A @ cov @ A.T, rtol=1e-11, atol=1e-11)


def test_the_unscented_transform_of_a_quadratic_matches_monte_carlo():
    """h(x) = (x1², x2 + x1/2) of a Gaussian with independent coordinates: the mean is exact,
    and with κ = 3 − n (Julier's choice, which matches the Gaussian's fourth moment along each
    axis) so is the covariance, which Monte Carlo confirms within its sampling error. (2n + 1
    points cannot carry every fourth moment: a product of two squared coordinates is off by
    2·s1·s2, and the defaults κ = 0, β = 2 over-count the variance of x1² by s⁴ in 2-D; the
    transform is exact with them for a scalar, checked last.)"""
    mean = torch.tensor([[0.7, -0.4]], dtype=torch.float64)
    var = torch.tensor([0.5, 0.3], dtype=torch.float64)
    cov = torch.diag(var)[None]

    def h(x):
        return torch.stack([x[:, 0] ** 2, x[:, 1] + 0.5 * x[:, 0]], -1)

    mu, S = _transform(h, mean, cov, params=(1.0, 0.0, 1.0))
    (m1, m2), (s1, s2) = mean[0].tolist(), var.tolist()
    exact_mean = torch.tensor([m1**2 + s1, m2 + 0.5 * m1], dtype=torch.float64)
    exact_cov = torch.tensor([[4 * m1**2 * s1 + 2 * s1**2, m1 * s1],  # cov(x1², x1/2) = m1·s1
                              [m1 * s1, s2 + 0.25 * s1]], dtype=torch.float64)
    torch.testing.assert_close(mu[0], exact_mean, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(S[0], exact_cov, rtol=1e-12, atol=1e-12)
    g = torch.Generator().manual_seed(1)
    M = 400_000
    vals = h(torch.randn(M, 2, generator=g, dtype=torch.float64) * var.sqrt() + mean)
    torch.testing.assert_close(vals.mean(0), mu[0], rtol=0, atol=5 * float(vals.std(0).max()) / M**0.5)
    torch.testing.assert_close(torch.cov(vals.T), S[0], rtol=0.02, atol=0.01)
    # the scalar quadratic's variance 4m²s² + 2s⁴ is exact with the defaults (β = 2)
    _, S1 = _transform(lambda x: x**2, mean[:, :1], cov[:, :1, :1])
    assert float(S1) == pytest.approx(4 * m1**2 * s1 + 2 * s1**2, rel=1e-12)


class _Curved(System):
    """x+ = (x1 + 0.1 sin x2, 0.9 x2) + (0, u); y = x1² + x2: nonlinear in both f and h."""

    def __init__(self):
        super().__init__(name="curved", state_dim=2, input_dim=1, output_dim=1, process_cov=0.05,
                         measurement_cov=[[0.1]], initial_mean=[0.0, 0.0], initial_cov=0.5)

    def f(self, x, u):
        return torch.stack([x[:, 0] + 0.1 * torch.sin(x[:, 1]), 0.9 * x[:, 1] + u[:, 0]], -1)

    def h(self, x, u):
        return (x[:, 0] ** 2 + x[:, 1])[:, None]


def test_the_ce_step_takes_y_as_the_predicted_measurement():
    sys = _Curved()
    g = torch.Generator().manual_seed(2)
    mean = torch.randn(4, 2, generator=g, dtype=torch.float64)
    cov = torch.eye(2, dtype=torch.float64).repeat(4, 1, 1) * 0.3
    u = torch.randn(4, 1, generator=g, dtype=torch.float64)
    w = ukf.weights(2, 1.0, 2.0, 0.0)
    ce = UKF.transition(sys, mean, cov, u, None)
    assert torch.equal(ce.mean_filt, mean)  # the mean stays on its prediction
    y_hat = torch.einsum("p,bpq->bq", _wm(w), sys.h(ukf.sigma_points(mean, cov, w.spread).reshape(-1, 2),
                                                 u.repeat_interleave(5, 0)).reshape(4, 5, 1))
    measured = UKF.transition(sys, mean, cov, u, y_hat)
    torch.testing.assert_close(ce.mean, measured.mean, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(ce.cov, measured.cov, rtol=1e-12, atol=1e-12)
    # and the covariance did update: below the prediction from Σ_{k|k-1} without a measurement
    pts = ukf.sigma_points(mean, cov, w.spread)
    fx = sys.f(pts.reshape(-1, 2), u.repeat_interleave(5, 0)).reshape(4, 5, 2)
    d = fx - torch.einsum("p,bpq->bq", torch.tensor(w.wm, dtype=torch.float64), fx)[:, None]
    no_update = torch.einsum("p,bpi,bpj->bij", _wc(w), d, d) + sys.process_cov
    assert bool((torch.diagonal(no_update - ce.cov, dim1=-2, dim2=-1).sum(-1) > 1e-3).all())


@pytest.mark.parametrize("params,needle", [
    ((0.0, 2.0, 0.0), "alpha must be > 0"),
    ((1.0, 2.0, -3.0), "n \\+ λ"),
    ((0.1, 0.0, 0.0), "centre covariance weight Wc_0"),
    ((float("nan"), 2.0, 0.0), "alpha must be a finite number"),
])
def test_bad_parameters_are_refused_by_name(paper, params, needle):
    alpha, beta, kappa = params
    mean, cov = torch.zeros(1, 3, dtype=torch.float64), torch.eye(3, dtype=torch.float64)[None]
    with pytest.raises(ConfigError, match=needle):
        filters.UKF(alpha=alpha, beta=beta, kappa=kappa).step(
            paper, mean, cov, torch.zeros(1, 1, dtype=torch.float64))


def test_bad_inputs_are_refused_as_by_the_ekf(paper):
    mean, cov, u = torch.zeros(2, 3), torch.eye(3).repeat(2, 1, 1), torch.zeros(2, 1)
    mean, cov, u = mean.double(), cov.double(), u.double()
    with pytest.raises(ShapeError, match="cov"):
        UKF.step(paper, mean, cov[:1], u)
    bad = cov.clone()
    bad[1] = -bad[1]
    with pytest.raises(CovarianceError, match=r"cov\[1\]"):
        UKF.step(paper, mean, bad, u)


def test_divergence_names_the_trajectory():
    sys = LinearSystem(A=[[1e200]], B=[[1.0]], C=[[1.0]], process_cov=[[1.0]], measurement_cov=[[1.0]])
    mean = torch.zeros(3, 1, dtype=torch.float64)
    cov = torch.tensor([[[1e-300]], [[1e200]], [[1e-300]]], dtype=torch.float64)
    with pytest.raises(FilterDivergenceError, match=r"UKF diverged.*\[1\]") as info:
        UKF.step(sys, mean, cov, torch.zeros(3, 1, dtype=torch.float64))
    assert info.value.trajectories == [1]


@pytest.mark.parametrize("p", [1, 2])
def test_the_gain_is_c_times_the_inverse_innovation_covariance_or_nan(p):
    """C S⁻¹ as the UKF's update takes it (``_linalg.DENSE.solve_spd``: one measurement's by a
    division, more by Cholesky) against a dense solve, and NaN — never a number — where S is
    not positive definite or not finite."""
    g = torch.Generator().manual_seed(p)
    a = torch.randn(6, p, p + 1, generator=g, dtype=torch.float64)
    S = a @ a.mT + 0.1 * torch.eye(p, dtype=torch.float64)
    C = torch.randn(6, 3, p, generator=g, dtype=torch.float64)
    S[3] = -S[3]  # negative definite
    S[4] = float("nan")
    S[5, 0, 0] = 0.0
    gain = _linalg.DENSE.solve_spd(S, C.mT).mT
    ok = torch.tensor([True, True, True, False, False, p > 1 and bool(
        torch.linalg.cholesky_ex(S[5])[1] == 0)])
    want = torch.linalg.solve(S[ok], C[ok].mT).mT
    torch.testing.assert_close(gain[ok], want, rtol=1e-12, atol=1e-12)
    assert bool(gain[~ok].isnan().all())
