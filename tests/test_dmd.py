import pytest
import torch
from conftest import fit_dmd

from deepksoc import models
from deepksoc.errors import ConfigError, ModelFileError, NonFiniteError, ShapeError


def _linear_eta_data(seed, n=2, m=1, N=6, T=30, drift=False):
    d = n + n * (n + 1) // 2
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(d, d, generator=g, dtype=torch.float64)
    A = 0.9 * A / torch.linalg.eigvals(A).abs().max()
    B = torch.randn(d, m, generator=g, dtype=torch.float64)
    a = torch.randn(d, generator=g, dtype=torch.float64) if drift else torch.zeros(d, dtype=torch.float64)
    eta = torch.empty(N, T + 1, d, dtype=torch.float64)
    eta[:, 0] = torch.randn(N, d, generator=g, dtype=torch.float64)
    u = torch.randn(N, T, m, generator=g, dtype=torch.float64)
    for k in range(T):
        eta[:, k + 1] = eta[:, k] @ A.T + u[:, k] @ B.T + a
    return eta, u, A, B, a


def test_dmd_recovers_a_known_linear_model_exactly():
    eta, u, A, B, _ = _linear_eta_data(0)
    m = fit_dmd(eta, u, constant=False)
    torch.testing.assert_close(m.A, A, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(m.B, B, rtol=1e-9, atol=1e-10)
    assert m.constant_index is None


def test_dmd_with_constant_recovers_the_affine_drift():
    eta, u, A, B, a = _linear_eta_data(1, drift=True)
    m = fit_dmd(eta, u)
    d = eta.shape[-1]
    assert m.lifted_dim == d + 1 and m.constant_index == d
    torch.testing.assert_close(m.A[:d, :d], A, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(m.A[:d, d], a, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(m.A[d], torch.eye(d + 1, dtype=torch.float64)[d])
    assert float(m.B[d].abs().max()) == 0.0


def test_dmd_prediction_matches_the_data_it_recovers():
    eta, u, *_ = _linear_eta_data(2)
    m = fit_dmd(eta, u, constant=False)
    torch.testing.assert_close(m.predict(eta[:, 0], u), eta, rtol=1e-8, atol=1e-9)


def test_encoder_keeps_eta_first_and_adds_observables():
    eta, u, *_ = _linear_eta_data(3)
    m = fit_dmd(eta, u, observables=["elu", "square"], ridge=1e-8)
    psi = m.encode(eta[:, 0])
    d = eta.shape[-1]
    assert psi.shape[-1] == 3 * d + 1
    torch.testing.assert_close(psi[:, :d], eta[:, 0])
    torch.testing.assert_close(psi[:, 2 * d:3 * d], eta[:, 0] ** 2)
    assert bool((psi[:, -1] == 1).all())


def test_scaling_changes_nothing_but_conditioning():
    eta, u, *_ = _linear_eta_data(4)
    eta = eta * torch.tensor([1e3, 1, 1e-2, 1, 1], dtype=torch.float64)
    a = fit_dmd(eta, u, scale=True)
    b = fit_dmd(eta, u, scale=False)
    torch.testing.assert_close(a.A, b.A, rtol=1e-6, atol=1e-8)


def test_model_file_round_trip(tmp_path):
    eta, u, *_ = _linear_eta_data(5)
    m = fit_dmd(eta, u, observables=["elu"], ridge=1e-6)
    path = models.save_model(m, tmp_path / "m.pt", {"note": "x"})
    back = models.load_model(path)
    assert back.observables == ["elu"] and back.constant
    torch.testing.assert_close(back.A, m.A)
    torch.testing.assert_close(back.encode(eta[:, 3]), m.encode(eta[:, 3]))


def test_corrupted_or_foreign_model_files_are_refused(tmp_path):
    eta, u, *_ = _linear_eta_data(6)
    path = models.save_model(fit_dmd(eta, u), tmp_path / "m.pt")
    blob = torch.load(path, weights_only=True)
    blob["state"]["_A"][0, 0] += 1.0
    torch.save(blob, tmp_path / "tampered.pt")
    with pytest.raises(ModelFileError, match="checksum mismatch"):
        models.load_model(tmp_path / "tampered.pt")
    raw = path.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelFileError, match="cannot be read"):
        models.load_model(tmp_path / "trunc.pt")
    torch.save({"hello": 1}, tmp_path / "foreign.pt")
    with pytest.raises(ModelFileError, match="not a deepksoc model"):
        models.load_model(tmp_path / "foreign.pt")
    with pytest.raises(ModelFileError, match="no such"):
        models.load_model(tmp_path / "missing.pt")


class _Evil:
    def __reduce__(self):
        return (exec, ("open('/tmp/deepksoc_pwned', 'w').write('x')",))


def test_a_pickle_payload_never_executes(tmp_path):
    import os

    torch.save({"format": "deepksoc-model", "payload": _Evil()}, tmp_path / "evil.pt")
    if os.path.exists("/tmp/deepksoc_pwned"):
        os.remove("/tmp/deepksoc_pwned")
    with pytest.raises(ModelFileError, match="cannot be read"):
        models.load_model(tmp_path / "evil.pt")
    assert not os.path.exists("/tmp/deepksoc_pwned")


def test_fit_refuses_bad_input():
    eta, u, *_ = _linear_eta_data(7)
    with pytest.raises(ShapeError, match="u"):
        fit_dmd(eta, u[:, :-1])
    with pytest.raises(ShapeError, match="not n"):
        fit_dmd(eta[..., :4], u)
    bad = eta.clone()
    bad[2, 3, 1] = float("nan")
    with pytest.raises(NonFiniteError, match=r"eta.*\(2, 3, 1\)"):
        fit_dmd(bad, u)
    with pytest.raises(ConfigError, match="unknown.*'cubic'"):
        fit_dmd(eta, u, observables=["cubic"])
    with pytest.raises(ConfigError, match="ridge"):
        fit_dmd(eta, u, ridge=-1.0)


def test_rank_deficient_data_are_refused_without_ridge():
    eta, u, *_ = _linear_eta_data(8)
    u = torch.zeros_like(u)  # the input never moves: B is not identifiable
    with pytest.raises(ConfigError, match="rank"):
        fit_dmd(eta, u)
    fit_dmd(eta, u, ridge=1e-6)  # ridge makes it well posed


def test_a_coordinate_at_rounding_level_is_a_zero_not_a_direction():
    """A filter that keeps an entry of chol Σ at zero leaves it at ~1e-30 (rounding): with a
    ridge it gets no weight, rather than being scaled up to unit RMS and fitted to noise."""
    eta, u, A, B, _ = _linear_eta_data(9)
    tiny = 1e-30 * torch.randn(eta.shape[:2], generator=torch.Generator().manual_seed(1),
                               dtype=torch.float64)
    eta = eta.clone()
    eta[..., 3] = tiny  # a coordinate the data never move
    m = fit_dmd(eta, u, ridge=1e-9)
    assert float(m.A.abs().max()) < 10 and float(m.B.abs().max()) < 10
    with pytest.raises(ConfigError, match="rank"):
        fit_dmd(eta, u)
