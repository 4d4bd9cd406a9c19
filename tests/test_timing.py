"""Decision timing: `predicted` (the paper's predictor form) and `current` (decide after the
update with y_k), against the textbook Kalman filter in each form."""

import dataclasses

import numpy as np
import pytest
import torch
from conftest import assert_same_to_rounding, random_linear, rounding_tolerance

from deepksoc import filters, simulate
from deepksoc.errors import ConfigError, FilterMismatchError
from deepksoc.simulate.policy import Policy

UKF = filters.UKF(alpha=1.0, beta=2.0, kappa=0.0)
GAUSSIAN = [filters.EKF(), UKF]


def _current(f):
    return dataclasses.replace(f, timing="current")


def kalman_current(a, x0, P0, us, ys):
    """The current-estimate Kalman filter in numpy: from x_{0|0}, P_{0|0}, each step predicts
    with u_k, then updates with y_{k+1} = C x_{k+1} + D u_k + v. Returns x_{k|k}, P_{k|k}."""
    A, B, C, D, W, V = a
    x, P = np.array(x0, float), np.array(P0, float)
    xs, Ps = [x.copy()], [P.copy()]
    for u, y in zip(us, ys):
        x, P = A @ x + B @ u, A @ P @ A.T + W
        S = C @ P @ C.T + V
        K = P @ C.T @ np.linalg.inv(S)
        x = x + K @ (y - C @ x - D @ u)
        P = (np.eye(len(x)) - K @ C) @ P
        xs.append(x.copy())
        Ps.append(P.copy())
    return xs, Ps


def _arrays(sys):
    return [t.numpy() for t in (sys.A, sys.B, sys.C, sys.D, sys.process_cov,
                                sys.measurement_cov)]


@pytest.mark.parametrize("filt", GAUSSIAN, ids=["ekf", "ukf"])
def test_a_current_timing_step_is_the_current_estimate_kalman_filter(filt):
    sys = random_linear(3, n=3, m=2, p=2)
    g = torch.Generator().manual_seed(0)
    B, T = 3, 12
    mean = torch.randn(B, 3, generator=g, dtype=torch.float64)
    cov = torch.eye(3, dtype=torch.float64).repeat(B, 1, 1) * 1.5
    us = torch.randn(B, T, 2, generator=g, dtype=torch.float64)
    ys = torch.randn(B, T, 2, generator=g, dtype=torch.float64)
    f = _current(filt)
    m, c = mean, cov
    for k in range(T):
        m, c = f.step(sys, m, c, us[:, k], ys[:, k])
    for b in range(B):
        xs, Ps = kalman_current(_arrays(sys), mean[b].numpy(), cov[b].numpy(), us[b].numpy(),
                                ys[b].numpy())
        np.testing.assert_allclose(m[b].numpy(), xs[-1], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(c[b].numpy(), Ps[-1], rtol=1e-9, atol=1e-9)


def test_the_ce_rollout_of_current_timing_predicts_then_updates_with_zero_innovation():
    sys = random_linear(5, n=2, m=1, p=1)
    g = torch.Generator().manual_seed(1)
    mean0 = torch.randn(4, 2, generator=g, dtype=torch.float64)
    cov0 = torch.eye(2, dtype=torch.float64).repeat(4, 1, 1)
    u = torch.randn(4, 6, 1, generator=g, dtype=torch.float64)
    f = _current(filters.EKF())
    ro = simulate.rollout(sys, mean0, cov0, u, filter=f, compile=False)
    A, Bm, C, _, W, V = _arrays(sys)
    for b in range(4):
        x, P = mean0[b].numpy(), cov0[b].numpy()
        for k in range(6):
            x, P = A @ x + Bm @ u[b, k].numpy(), A @ P @ A.T + W
            K = P @ C.T @ np.linalg.inv(C @ P @ C.T + V)
            P = (np.eye(2) - K @ C) @ P
        np.testing.assert_allclose(ro.mean[b, -1].numpy(), x, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ro.cov[b, -1].numpy(), P, rtol=1e-9, atol=1e-12)
    # the other timing's η is another sequence: the rollouts differ
    other = simulate.rollout(sys, mean0, cov0, u, filter=filters.EKF(), compile=False)
    assert not torch.allclose(other.cov[:, -1], ro.cov[:, -1])


class _Recording(Policy):
    """u = −0.3 x̂₀, keeping every mean it was given."""

    def __init__(self):
        self.seen = []

    def __call__(self, mean, cov):
        self.seen.append(mean.clone())
        return -0.3 * mean[:, :1]


@pytest.mark.parametrize("filt", GAUSSIAN, ids=["ekf", "ukf"])
@pytest.mark.parametrize("fuse", [True, False])
def test_a_current_timing_loop_decides_on_the_update_with_the_latest_measurement(filt, fuse):
    sys = random_linear(2, n=2, m=1, p=1)
    T, B = 15, 3
    noise = simulate.sample_noise(sys, B, T, torch.Generator().manual_seed(4))
    policy = _Recording()
    f = _current(filt)
    run = simulate.closed_loop(sys, policy, noise, filter=f, compile=False, fuse=fuse)
    A, Bm, C, D, W, V = _arrays(sys)
    x, u, y = run.x.numpy(), run.u.numpy(), run.y.numpy()
    for b in range(B):
        # y of step k is taken at x_{k+1} under u_k
        for k in range(T):
            np.testing.assert_allclose(y[b, k], C @ x[b, k + 1] + D @ u[b, k]
                                       + noise.v[k, :, b].numpy(), rtol=1e-10, atol=1e-12)
        xs, Ps = kalman_current((A, Bm, C, D, W, V), sys.initial_mean.numpy(),
                                sys.initial_cov.numpy(), u[b], y[b])
        np.testing.assert_allclose(run.mean[b].numpy(), np.array(xs), rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(run.cov[b].numpy(), np.array(Ps), rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(run.mean_filt[b].numpy(), np.array(xs[:-1]), rtol=1e-9,
                                   atol=1e-10)
    if not fuse:  # the policy read x_{k|k}, the update with y_k included
        seen = torch.stack(policy.seen, 1).numpy()
        np.testing.assert_allclose(seen, run.mean[:, :T].numpy(), rtol=1e-12)
    # the innovation is that of y_{k+1} given the prediction with u_k
    y_hat, S = run.innovation
    P_pred = np.einsum("ij,btjk,lk->btil", A, run.cov[:, :T].numpy(), A) + W
    np.testing.assert_allclose(S.numpy(), np.einsum("ij,btjk,lk->btil", C, P_pred, C) + V,
                               rtol=1e-9)


def test_predicted_stays_the_default_and_files_record_only_the_other_timing():
    assert filters.EKF().timing == "predicted" == filters.PAPER_FILTER.timing
    assert filters.EKF().params() == {"name": "ekf"}
    current = _current(UKF)
    assert current.params()["timing"] == "current"
    assert filters.from_record(current.params()) == current
    assert current.file_suffix == "_ukf_current"
    assert filters.EKF().file_suffix == ""


def test_a_timing_mismatch_is_refused_by_name():
    with pytest.raises(FilterMismatchError, match="timing current.*Configure timing=current"):
        filters.check_recorded(_current(filters.EKF()), filters.EKF(), "dataset d.npz")
    with pytest.raises(ConfigError, match="timing: unknown decision timing 'now'"):
        filters.EKF(timing="now")


def _fused_and_called(system, filt, compile):
    from conftest import paper_cost

    from deepksoc import design, policies

    cost = paper_cost()
    policy = policies.CELQR(design.ce_gain(system, cost).K, cost)
    noise = simulate.seed_noise(system, range(5), 25, truncation=None, x0="prior")
    return [simulate.closed_loop(system, policy, noise, filter=filt, compile=compile, fuse=fuse)
            for fuse in (True, False)]


@pytest.mark.slow  # builds the fused kernels (make test-fast's minute is spent)
@pytest.mark.parametrize("filt", GAUSSIAN, ids=["ekf", "ukf"])
def test_the_fused_loop_of_current_timing_runs_as_the_loop_that_calls_the_policy(filt):
    from deepksoc import systems

    fused, called = _fused_and_called(systems.build("unknown_gain"), _current(filt), False)
    tol = rounding_tolerance(steps=fused.u.shape[1], width=fused.eta.shape[-1] + fused.x.shape[-1] + 1)
    for name in ("x", "eta", "mean_filt", "u", "y"):
        assert_same_to_rounding(getattr(fused, name), getattr(called, name), tol, name)


@pytest.mark.slow  # compiles the scalar kernels of current timing
def test_the_compiled_kernels_of_current_timing_run_as_the_eager_ones():
    from deepksoc import systems

    system = systems.build("unknown_gain")
    f = _current(filters.EKF())
    compiled, _ = _fused_and_called(system, f, True)
    eager, _ = _fused_and_called(system, f, False)
    for name in ("x", "eta", "u", "y"):
        torch.testing.assert_close(getattr(compiled, name), getattr(eager, name), rtol=1e-10,
                                   atol=1e-12)
    mean0 = torch.zeros(9000, 2, dtype=torch.float64)  # the row-wise compiled CE kernel
    cov0 = torch.eye(2, dtype=torch.float64).repeat(9000, 1, 1)
    u = torch.randn(9000, 4, 1, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    a = simulate.rollout(system, mean0, cov0, u, filter=f, compile=True)
    b = simulate.rollout(system, mean0, cov0, u, filter=f, compile=False)
    torch.testing.assert_close(a.eta, b.eta, rtol=1e-10, atol=1e-12)
