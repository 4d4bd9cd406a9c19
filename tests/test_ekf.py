import numpy as np
import pytest
import scipy.linalg
import torch
from conftest import random_linear
from hypothesis import given, settings
from hypothesis import strategies as st
from kalman_reference import assert_final_step_is_kalman, kalman_predictor, random_filter_problem

from deepksoc import _linalg, filters
from deepksoc.errors import CovarianceError, FilterDivergenceError, NonFiniteError, ShapeError
from deepksoc.systems import LinearSystem

EKF = filters.build("ekf")


def _np(t):
    return t.detach().numpy()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ekf_equals_kalman_filter_on_linear_system(seed):
    sys = random_linear(seed, n=3, m=2, p=2)
    g = torch.Generator().manual_seed(seed)
    B, T = 4, 25
    mean = torch.randn(B, 3, generator=g, dtype=torch.float64)
    cov = torch.eye(3, dtype=torch.float64).repeat(B, 1, 1) * 2.0
    us = torch.randn(B, T, 2, generator=g, dtype=torch.float64)
    ys = torch.randn(B, T, 2, generator=g, dtype=torch.float64)
    means, covs = [mean], [cov]
    for k in range(T):
        mean, cov = EKF.step(sys, mean, cov, us[:, k], ys[:, k])
        means.append(mean)
        covs.append(cov)
    for b in range(B):
        xs, Ps = kalman_predictor(_np(sys.A), _np(sys.B), _np(sys.C), _np(sys.D),
                                  _np(sys.process_cov), _np(sys.measurement_cov),
                                  _np(means[0][b]), _np(covs[0][b]), _np(us[b]), _np(ys[b]))
        for k in range(T + 1):
            np.testing.assert_allclose(_np(means[k][b]), xs[k], rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(_np(covs[k][b]), Ps[k], rtol=1e-10, atol=1e-10)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 5), m=st.integers(1, 2), p=st.integers(1, 3),
       radius=st.floats(0.3, 1.5), T=st.integers(1, 20))
def test_ekf_equals_kalman_filter_on_random_stable_and_unstable_systems(seed, n, m, p, radius, T):
    sys = random_linear(seed % 100_000, n=n, m=m, p=p, radius=radius)
    problem = random_filter_problem(sys, seed, T)  # random SPD Σ0
    mean, cov, us, ys = problem
    for k in range(T):
        mean, cov = EKF.step(sys, mean, cov, us[:, k], ys[:, k])
    assert_final_step_is_kalman(sys, problem, mean, cov, rtol=1e-8)


def test_covariance_converges_to_filtering_riccati_solution():
    sys = random_linear(7, n=3, m=1, p=1)
    P = scipy.linalg.solve_discrete_are(_np(sys.A).T, _np(sys.C).T, _np(sys.process_cov),
                                        _np(sys.measurement_cov))
    mean = torch.zeros(1, 3, dtype=torch.float64)
    cov = torch.eye(3, dtype=torch.float64)[None] * 5.0
    for _ in range(400):
        mean, cov = EKF.step(sys, mean, cov, torch.zeros(1, 1, dtype=torch.float64))
    np.testing.assert_allclose(_np(cov[0]), P, rtol=1e-9, atol=1e-10)


def test_scalar_and_dense_backends_agree(paper):
    g = torch.Generator().manual_seed(3)
    B = 16
    mean = torch.randn(B, 3, generator=g, dtype=torch.float64) * 2 + 1
    L = torch.tril(torch.randn(B, 3, 3, generator=g, dtype=torch.float64))
    cov = L @ L.transpose(-1, -2) + 0.1 * torch.eye(3, dtype=torch.float64)
    u = torch.randn(B, 1, generator=g, dtype=torch.float64)
    y = torch.randn(B, 1, generator=g, dtype=torch.float64)
    outs = []
    for ops in (_linalg.SCALAR, _linalg.DENSE):
        mf, mn, cn = EKF.transition_ops(
            ops, paper, ops.col_from_batch_first(mean), ops.from_batch_first(cov), u, y)
        outs.append((ops.col_to_batch_first(mf), ops.col_to_batch_first(mn), ops.to_batch_first(cn)))
    for a, b in zip(*outs):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_scalar_backend_solves_multi_output_systems():
    sys = random_linear(11, n=4, m=1, p=3)
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(5, 4, generator=g, dtype=torch.float64)
    cov = torch.eye(4, dtype=torch.float64).repeat(5, 1, 1)
    u = torch.randn(5, 1, generator=g, dtype=torch.float64)
    y = torch.randn(5, 3, generator=g, dtype=torch.float64)
    res = []
    for ops in (_linalg.SCALAR, _linalg.DENSE):
        _, mn, cn = EKF.transition_ops(
            ops, sys, ops.col_from_batch_first(mean), ops.from_batch_first(cov), u, y)
        res.append((ops.col_to_batch_first(mn), ops.to_batch_first(cn)))
    torch.testing.assert_close(res[0][0], res[1][0], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(res[0][1], res[1][1], rtol=1e-12, atol=1e-12)


def test_step_outputs_are_symmetric_and_positive_definite(paper):
    mean = torch.tensor([[5.0, 1.0, 0.0], [-4.0, 0.0, 1.0]], dtype=torch.float64)
    cov = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1)
    for _ in range(50):
        mean, cov = EKF.step(paper, mean, cov, torch.zeros(2, 1, dtype=torch.float64))
        assert torch.equal(cov, cov.transpose(-1, -2))
        assert bool((torch.linalg.eigvalsh(cov) > 0).all())


@pytest.mark.parametrize(
    "field,value,error,needle",
    [
        ("mean", torch.zeros(2, 2), ShapeError, "mean"),
        ("cov", torch.eye(3).repeat(3, 1, 1), ShapeError, "cov"),
        ("u", torch.zeros(2, 2), ShapeError, "u"),
        ("mean", torch.tensor([[0.0, float("nan"), 0.0]] * 2), NonFiniteError, "mean"),
        ("u", torch.tensor([[float("inf")]] * 2), NonFiniteError, "u"),
        ("cov", torch.stack([torch.eye(3), -torch.eye(3)]), CovarianceError, "cov[1]"),
        ("cov", torch.stack([torch.eye(3), torch.eye(3) + torch.triu(torch.ones(3, 3), 1)]),
         CovarianceError, "not symmetric"),
    ],
)
def test_step_refuses_bad_input(paper, field, value, error, needle):
    args = {"mean": torch.zeros(2, 3), "cov": torch.eye(3).repeat(2, 1, 1), "u": torch.zeros(2, 1)}
    args[field] = value
    args = {k: v.double() for k, v in args.items()}
    with pytest.raises(error, match=needle.replace("[", r"\[").replace("]", r"\]")):
        EKF.step(paper, args["mean"], args["cov"], args["u"])


def test_step_refuses_nan_measurement(paper):
    with pytest.raises(NonFiniteError, match="y"):
        EKF.step(paper, torch.zeros(1, 3, dtype=torch.float64),
                 torch.eye(3, dtype=torch.float64)[None], torch.zeros(1, 1, dtype=torch.float64),
                 torch.tensor([[float("nan")]], dtype=torch.float64))


def test_divergence_names_the_trajectory():
    sys = LinearSystem(A=[[1e200]], B=[[1.0]], C=[[1.0]], process_cov=[[1.0]],
                       measurement_cov=[[1.0]])
    mean = torch.zeros(3, 1, dtype=torch.float64)
    cov = torch.tensor([[[1e-300]], [[1e200]], [[1e-300]]], dtype=torch.float64)
    with pytest.raises(FilterDivergenceError, match=r"\[1\]") as info:
        EKF.step(sys, mean, cov, torch.zeros(3, 1, dtype=torch.float64))
    assert info.value.trajectories == [1]
