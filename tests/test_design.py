import numpy as np
import pytest
import scipy.linalg
import torch
from conftest import paper_cost
from hypothesis import given, settings
from hypothesis import strategies as st

from deepksoc import design, models, systems
from deepksoc.errors import (
    ConfigError,
    CovarianceError,
    DesignError,
    UndetectableError,
    UnstabilisableError,
)


def _dare_residual(A, B, Q, R, K, P):
    return A.T @ P @ A - P - A.T @ P @ B @ K + Q


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 6), m=st.integers(1, 3),
       radius=st.floats(0.2, 1.8))
def test_lqr_gain_solves_the_riccati_equation_or_refuses(seed, n, m, radius):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= radius / max(1e-9, np.abs(np.linalg.eigvals(A)).max())
    B = rng.standard_normal((n, m))
    M = rng.standard_normal((n, n))
    Q = M @ M.T + 1e-3 * np.eye(n)
    R = np.eye(m)
    # a random B makes (A, B) controllable and Q > 0 makes the cost observable: the DARE has a
    # stabilising solution, so the only refusal allowed is of a solution beyond the size limits
    P_ref = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K_ref = np.linalg.solve(R + B.T @ P_ref @ B, B.T @ P_ref @ A)
    oversized = np.abs(K_ref).max() > design.MAX_GAIN or np.abs(P_ref).max() > design.MAX_RICCATI
    if oversized:
        with pytest.raises(DesignError, match="absurd"):
            design.lqr(A, B, Q, R)
        return
    res = design.lqr(A, B, Q, R)
    K, P = res.K.numpy(), res.P.numpy()
    assert np.abs(_dare_residual(A, B, Q, R, K, P)).max() <= 1e-7 * max(1, np.abs(P).max())
    assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 1
    np.testing.assert_allclose(P, P_ref, rtol=1e-7, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 6), m=st.integers(1, 2),
       radius=st.floats(0.2, 1.8), hidden=st.one_of(st.none(), st.floats(0.2, 0.9), st.floats(1.1, 1.8)))
def test_lqr_refuses_exactly_the_unstabilisable_systems(seed, n, m, radius, hidden):
    """A random system, optionally with one mode λ = ``hidden`` the input cannot reach, seen
    through a random change of basis: the design succeeds (Riccati residual, stable loop) unless
    that mode is unstable, and then it is refused naming λ."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= radius / max(1e-9, np.abs(np.linalg.eigvals(A)).max())
    B = rng.standard_normal((n, m))
    if hidden is not None:
        A[0, :], A[:, 0], A[0, 0] = 0.0, 0.0, hidden
        B[0] = 0.0
        A[1:, 0] = rng.standard_normal(n - 1)  # the hidden mode still drives the others
    T = rng.standard_normal((n, n)) + 3 * np.eye(n)
    A, B = np.linalg.solve(T, A @ T), np.linalg.solve(T, B)
    Q, R = np.eye(n), np.eye(m)
    if hidden is not None and hidden > 1:
        with pytest.raises(UnstabilisableError) as info:
            design.lqr(A, B, Q, R)
        assert abs(info.value.eigenvalue - hidden) < 1e-6
        return
    P_ref = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K_ref = np.linalg.solve(R + B.T @ P_ref @ B, B.T @ P_ref @ A)
    if np.abs(K_ref).max() > design.MAX_GAIN or np.abs(P_ref).max() > design.MAX_RICCATI:
        with pytest.raises(DesignError, match="absurd"):  # the one refusal allowed here
            design.lqr(A, B, Q, R)
        return
    res = design.lqr(A, B, Q, R)
    K, P = res.K.numpy(), res.P.numpy()
    assert np.abs(_dare_residual(A, B, Q, R, K, P)).max() <= 1e-7 * max(1, np.abs(P).max())
    assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 1
    assert res.report["spectral_radius"] < 1


def test_unstabilisable_pair_is_refused_with_the_eigenvalue():
    A = np.diag([1.5, 0.5])
    B = np.array([[0.0], [1.0]])  # the unstable mode 1.5 is not reachable
    with pytest.raises(UnstabilisableError, match=r"1\.5") as info:
        design.lqr(A, B, np.eye(2), np.eye(1))
    assert abs(info.value.eigenvalue - 1.5) < 1e-12


def test_undetectable_pair_is_refused_with_the_eigenvalue():
    A = np.diag([1.2, 0.5])
    B = np.eye(2)
    Q = np.diag([0.0, 1.0])  # the unstable mode 1.2 is invisible to the cost
    with pytest.raises(UndetectableError, match=r"1\.2") as info:
        design.lqr(A, B, Q, np.eye(2))
    assert abs(info.value.eigenvalue - 1.2) < 1e-12


def test_stable_undetected_modes_are_fine():
    A = np.diag([0.9, 0.5])
    res = design.lqr(A, np.eye(2), np.diag([0.0, 1.0]), np.eye(2))
    assert res.report["spectral_radius"] < 1


@pytest.mark.parametrize("Q,R,err,needle", [
    (-np.eye(2), np.eye(1), CovarianceError, "Q: must be positive semi-definite"),
    (np.eye(2), np.zeros((1, 1)), CovarianceError, "R: must be positive definite"),
    (np.eye(3), np.eye(1), ValueError, r"Q: expected shape \(2, 2\)"),
    (np.array([[1.0, 1.0], [0.0, 1.0]]), np.eye(1), CovarianceError, "Q: not symmetric"),
])
def test_bad_weights_are_refused(Q, R, err, needle):
    with pytest.raises(err, match=needle):
        design.lqr(np.diag([0.5, 0.2]), np.array([[1.0], [0.0]]), Q, R)


def test_nan_in_A_is_refused():
    with pytest.raises(ValueError, match="A: contains NaN"):
        design.lqr(np.array([[np.nan]]), np.eye(1), np.eye(1), np.eye(1))


def test_absurd_gains_are_refused():
    # barely controllable unstable mode: the gain must be astronomically large
    A = np.array([[2.0]])
    B = np.array([[1e-8]])
    with pytest.raises(DesignError, match="absurd"):
        design.lqr(A, B, np.eye(1), np.eye(1))


def _affine_model(seed=0, d=5):
    """A DMD model with a constant whose non-constant part is a known (A, B, drift)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((d, d))
    A *= 1.1 / np.abs(np.linalg.eigvals(A)).max()  # open loop unstable
    B = rng.standard_normal((d, 1))
    a = rng.standard_normal(d)
    Af = np.zeros((d + 1, d + 1))
    Af[:d, :d], Af[:d, d], Af[d, d] = A, a, 1.0
    Bf = np.vstack([B, np.zeros((1, 1))])
    return Af, Bf, A, B, a


def test_constant_coordinate_affine_formulation():
    Af, Bf, A, B, a = _affine_model()
    d = A.shape[0]
    Q = np.zeros((d + 1, d + 1))
    Q[:d, :d] = np.eye(d)
    res = design.lqr(Af, Bf, Q, np.eye(1), constant_index=d)
    K = res.K.numpy()
    # the non-constant columns are the plain LQR gain of (A, B)
    P = scipy.linalg.solve_discrete_are(A, B, np.eye(d), np.eye(1))
    K_plain = np.linalg.solve(np.eye(1) + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(K[:, :d], K_plain, rtol=1e-9, atol=1e-10)
    # the closed loop converges to the cheapest equilibrium, whose cost is reported
    psi = np.concatenate([np.zeros(d), [1.0]])
    for _ in range(3000):
        psi = Af @ psi - Bf @ (K @ psi)
    z, u = psi[:d], -(K @ psi)
    np.testing.assert_allclose(z, A @ z + a + B @ u, atol=1e-9)
    assert z @ z + u @ u == pytest.approx(res.report["equilibrium_cost"], rel=1e-8)
    # and no other equilibrium is cheaper: perturb ū along the equilibrium manifold
    M = np.eye(d) - A
    for du in (-0.1, 0.1):
        u2 = u + du
        z2 = np.linalg.solve(M, a + B @ u2)
        assert z2 @ z2 + u2 @ u2 >= z @ z + u @ u - 1e-12


def test_discounted_gain_approaches_the_affine_gain():
    Af, Bf, A, B, _ = _affine_model(1)
    d = A.shape[0]
    Q = np.zeros((d + 1, d + 1))
    Q[:d, :d] = np.eye(d)
    affine = design.lqr(Af, Bf, Q, np.eye(1), constant_index=d).K.numpy()
    disc = design.lqr(Af, Bf, Q, np.eye(1), constant_index=d, discount=0.999999).K.numpy()
    np.testing.assert_allclose(disc, affine, rtol=1e-3, atol=1e-3)


def test_an_undeclared_held_coordinate_is_split_off_like_the_constant():
    # a coordinate no input moves and that keeps its value (row [e_i, 0]) has no stabilising
    # Riccati solution; split off, its column is the constant's, scaled by its value
    Af, Bf, A, B, _ = _affine_model(2)
    d = A.shape[0]
    Q = np.eye(d + 1)
    declared = design.lqr(Af, Bf, Q, np.eye(1), constant_index=d)
    held = design.lqr(Af, Bf, Q, np.eye(1))
    np.testing.assert_allclose(held.K.numpy(), declared.K.numpy(), rtol=1e-10, atol=1e-12)
    assert held.report["held_coordinates"] == [d]


def test_a_held_mode_that_moves_is_still_refused():
    # the same unit mode in mixed coordinates is no coordinate's row: refused, not split
    Af, Bf, *_ = _affine_model(2)
    T = np.random.default_rng(0).standard_normal(Af.shape) + 3 * np.eye(Af.shape[0])
    with pytest.raises(UnstabilisableError, match=r"\|λ\| = 1"):
        design.lqr(T @ Af @ np.linalg.inv(T), T @ Bf, np.eye(Af.shape[0]), np.eye(1))


def test_unknown_gain_ce_gain_is_the_scalar_lqr_gain_at_the_prior_gain():
    system = systems.build("unknown_gain", initial_mean=[0.0, 2.0])
    b = 2.0
    p = scipy.linalg.solve_discrete_are(np.eye(1), np.array([[b]]), np.eye(1), np.eye(1))[0, 0]
    k = b * p / (1.0 + b * b * p)
    np.testing.assert_allclose(design.ce_gain(system, paper_cost()).K.numpy(), [[k, 0.0]], atol=1e-12)


def test_false_constant_declaration_is_refused():
    Af, Bf, *_ = _affine_model(3)
    Af[-1, 0] = 0.1
    with pytest.raises(DesignError, match="declared constant"):
        design.lqr(Af, Bf, np.eye(Af.shape[0]), np.eye(1), constant_index=Af.shape[0] - 1)


def test_lifted_cost_paper_and_reference():
    m = models.DMDModel(3, 1, observables=[], constant=True)
    Qp, R = paper_cost(uncertainty_weight=2.0).lifted(m)
    assert Qp.shape == (10, 10) and float(Qp[9].abs().sum()) == 0.0
    torch.testing.assert_close(Qp[:9, :9], torch.block_diag(torch.eye(3), 2 * torch.eye(6)).double())
    torch.testing.assert_close(R, torch.eye(1, dtype=torch.float64))
    Qr, _ = paper_cost(weighting="reference").lifted(m)
    assert float(Qr[:3].abs().sum()) == 0.0
    torch.testing.assert_close(Qr[3:9, 3:9], torch.eye(6, dtype=torch.float64))
    with pytest.raises(ConfigError, match="cost.weighting"):
        paper_cost(weighting="papr")


def test_the_lifted_weight_is_the_wide_sense_cost_on_eta():
    """Ψᵀ𝒬Ψ = xᵀQx + w·tr(QΣ) for Ψ = [η, 1] (Proposition 3), with a coupled Q."""
    from deepksoc import info_state

    cost = paper_cost(Q=[[2.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 1.5]], uncertainty_weight=0.7)
    m = models.DMDModel(3, 1, observables=[], constant=True)
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(4, 3, generator=g, dtype=torch.float64)
    L = torch.randn(4, 3, 3, generator=g, dtype=torch.float64).tril() + 3 * torch.eye(3)
    cov = L @ L.transpose(-1, -2)
    psi = m.encode(info_state.encode(mean, cov))
    Qpsi, _ = cost.lifted(m)
    lifted = torch.einsum("bi,ij,bj->b", psi, Qpsi, psi)
    torch.testing.assert_close(lifted, cost.belief_state_cost(mean, cov), rtol=1e-12, atol=1e-12)


def test_ce_gain_uses_exact_matrices_for_linear_plants(paper):
    res = design.ce_gain(paper, paper_cost())
    A, B = paper.A.numpy(), paper.B.numpy()
    P = scipy.linalg.solve_discrete_are(A, B, np.eye(3), np.eye(1))
    K = np.linalg.solve(np.eye(1) + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(res.K.numpy(), K, rtol=1e-10)


def test_a_badly_scaled_riccati_solution_is_polished_to_the_tolerance():
    """A lifted coordinate the data keep at zero (entries ~1e-30, as a DMD fit of the
    light-dark UKF data has) leaves scipy's Schur solution with a residual of ~1e-6; the
    Riccati map's fixed-point iterations bring it under the tolerance."""
    A = np.array([[1.0, 0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0, 0],
                  [-0.002723, -2.8e-05, 0.934316, 0, 0.009209, 0.030285], [0, 0, 0, 0, 0, 0],
                  [-0.002758, -3.5e-05, 0.010475, 0, 0.932646, 0.030586], [0, 0, 0, 0, 0, 1.0]])
    A[3] = [-2.42e-34, 1.07e-34, -8.55e-34, 5.57e-55, -1.01e-33, -1.01e-34]
    A[:3, 3] = [-2.21e-33, 1.74e-33, -1.90e-28]
    A[4, 3] = -1.43e-27
    B = np.array([[1.0, 0], [0, 1.0], [-0.000122, -6.8e-05], [0, 0], [-2.2e-05, -3.2e-05], [0, 0]])
    Q = np.diag([1.0, 1, 1, 1, 1, 0])
    keep = [0, 1, 2, 3, 4]
    P = scipy.linalg.solve_discrete_are(A[np.ix_(keep, keep)], B[keep], Q[np.ix_(keep, keep)], np.eye(2))
    raw = A[np.ix_(keep, keep)]
    K = np.linalg.solve(np.eye(2) + B[keep].T @ P @ B[keep], B[keep].T @ P @ raw)
    res = raw.T @ P @ raw - P - raw.T @ P @ B[keep] @ K + Q[np.ix_(keep, keep)]
    assert np.linalg.norm(res) / np.linalg.norm(P) > design.RICCATI_RTOL  # the case exists
    result = design.lqr(A, B, Q, np.eye(2), constant_index=5)
    assert result.report["riccati_residual"] < design.RICCATI_RTOL
