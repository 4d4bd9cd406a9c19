import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from deepksoc import info_state
from deepksoc.errors import CovarianceError, ShapeError


def _spd(seed, n, batch=()):
    g = torch.Generator().manual_seed(seed)
    M = torch.randn(*batch, n, n, generator=g, dtype=torch.float64)
    return M @ M.transpose(-1, -2) + 1e-3 * torch.eye(n, dtype=torch.float64)


def _psd(seed, n, rank):
    g = torch.Generator().manual_seed(seed + 10_000)
    M = torch.randn(n, rank, generator=g, dtype=torch.float64)
    return M @ M.T


def test_vech_is_column_by_column():
    L = torch.tensor([[1.0, 0, 0], [2.0, 4.0, 0], [3.0, 5.0, 6.0]], dtype=torch.float64)
    eta = info_state.encode(torch.zeros(1, 3, dtype=torch.float64), (L @ L.T)[None])
    assert eta[0, 3:].tolist() == pytest.approx([1, 2, 3, 4, 5, 6])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 8))
def test_decode_inverts_encode(seed, n):
    cov = _spd(seed, n, (4,))
    mean = torch.randn(4, n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    eta = info_state.encode(mean, cov)
    assert eta.shape == (4, info_state.eta_dim(n))
    m2, c2 = info_state.decode(eta)
    torch.testing.assert_close(m2, mean)
    torch.testing.assert_close(c2, cov, rtol=1e-10, atol=1e-10)
    # and encode inverts decode: the Cholesky factor with positive diagonal is unique
    torch.testing.assert_close(info_state.encode(m2, c2), eta, rtol=1e-8, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 7), rank=st.integers(0, 7),
       w=st.floats(0.0, 10.0))
def test_cost_weight_is_the_wide_sense_cost(seed, n, rank, w):
    Q = _psd(seed, n, min(rank, n))
    cov = _spd(seed, n, (3,))
    mean = torch.randn(3, n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    eta = info_state.encode(mean, cov)
    Qss = info_state.cost_weight(Q, uncertainty_weight=w)
    lhs = torch.einsum("bi,ij,bj->b", eta, Qss, eta)
    rhs = torch.einsum("bi,ij,bj->b", mean, Q, mean) + w * torch.einsum("ij,bji->b", Q, cov)
    torch.testing.assert_close(lhs, rhs, rtol=1e-9, atol=1e-9)


def test_cost_weight_structure_for_the_paper():
    Q = torch.eye(3, dtype=torch.float64)
    Qss = info_state.cost_weight(Q)
    assert Qss.shape == (9, 9)
    torch.testing.assert_close(Qss, torch.eye(9, dtype=torch.float64))


def test_a_covariance_shared_by_broadcast_encodes_as_its_copies():
    """A lookahead's branches share their covariance (an ``expand``): each distinct matrix is
    factored once, and η is that of the materialised copies."""
    mean = torch.randn(4, 6, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    cov = _spd(2, 3, (4, 1))
    shared = info_state.encode_unchecked(mean, cov.expand(4, 6, 3, 3))
    copied = info_state.encode(mean, cov.expand(4, 6, 3, 3).contiguous())
    torch.testing.assert_close(shared, copied, rtol=1e-14, atol=0.0)
    assert shared.shape == (4, 6, 9)


def test_encode_names_the_non_spd_matrix():
    cov = torch.eye(3, dtype=torch.float64).repeat(5, 1, 1)
    cov[3, 2, 2] = -1.0
    with pytest.raises(CovarianceError, match=r"cov\[3\]"):
        info_state.encode(torch.zeros(5, 3, dtype=torch.float64), cov)


def test_encode_refuses_mismatched_shapes():
    with pytest.raises(ShapeError, match="do not match"):
        info_state.encode(torch.zeros(5, 3), torch.eye(2).repeat(5, 1, 1))


def test_decode_refuses_a_dimension_that_is_no_eta():
    with pytest.raises(ShapeError, match="not n \\+ n\\(n\\+1\\)/2"):
        info_state.decode(torch.zeros(2, 8))


@pytest.mark.parametrize("Q,needle", [
    (-torch.eye(3), "positive semi-definite"),
    (torch.tensor([[1.0, 2.0], [0.0, 1.0]]), "not symmetric"),
    (torch.tensor([[float("nan")]]), "NaN"),
])
def test_cost_weight_refuses_bad_Q(Q, needle):
    with pytest.raises((CovarianceError, ValueError), match=needle):
        info_state.cost_weight(Q.double())


def test_cost_weight_refuses_negative_uncertainty_weight():
    with pytest.raises(CovarianceError, match="uncertainty_weight"):
        info_state.cost_weight(torch.eye(2, dtype=torch.float64), uncertainty_weight=-1.0)
