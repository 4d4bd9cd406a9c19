"""deepksoc.models.floor: the regression floor contains every lifted linear model."""

import itertools

import torch

from deepksoc.models import floor as prediction_floor


def test_monomials_are_every_product_up_to_the_degree_once():
    z = torch.randn(5, 3, dtype=torch.float64)
    cols = prediction_floor.monomials(z, 3)
    expected = [z[:, list(c)].prod(1, keepdim=True) for r in (1, 2, 3)
                for c in itertools.combinations_with_replacement(range(3), r)]
    assert len(cols) == len(expected) == 3 + 6 + 10
    got, want = torch.cat(cols, 1), torch.cat(expected, 1)
    for j in range(want.shape[1]):  # the same set of columns (order aside)
        assert min(float((got[:, i] - want[:, j]).abs().max()) for i in range(got.shape[1])) < 1e-12


def _lifted_data(n, H, A, B, lift, g):
    eta0 = torch.randn(n, 2, generator=g, dtype=torch.float64)
    u = torch.randn(n, H, 1, generator=g, dtype=torch.float64)
    z, out = lift(eta0), [eta0]
    for k in range(H):
        z = z @ A.T + u[:, k] @ B.T
        out.append(z[:, :2])
    return eta0, torch.stack(out, 1), u


def test_data_of_a_lifted_linear_model_is_fitted_exactly_and_a_state_dependent_input_is_not():
    g = torch.Generator().manual_seed(0)
    W = torch.randn(3, 2, generator=g, dtype=torch.float64)

    def lift(eta0):  # Ψ(η) = [η, tanh(Wη)]
        return torch.cat([eta0, torch.tanh(eta0 @ W.T)], 1)

    A = 0.4 * torch.randn(5, 5, generator=g, dtype=torch.float64)
    B = torch.randn(5, 1, generator=g, dtype=torch.float64)
    mean, std = torch.zeros(2, dtype=torch.float64), torch.ones(2, dtype=torch.float64)
    H = 6
    fit_data, held_data = (_lifted_data(n, H, A, B, lift, g) for n in (400, 100))
    fit, held = ((lift(e0), eta, u) for e0, eta, u in (fit_data, held_data))
    exact = prediction_floor.floor(fit, held, H, mean, std, ridge=1e-12)
    assert float(exact.max()) < 1e-12  # the class holds the model: the floor is zero

    # the same features miss a response to u that depends on η_0 (u·η_0 terms); the
    # state-dependent fit recovers its first step, which is linear in those products
    def bilinear_eta(e0, eta, u):
        eta = eta.clone()
        eta[:, 1] += u[:, 0] * e0[:, :1]
        return eta

    fit_b = (fit[0], bilinear_eta(fit_data[0], fit[1], fit[2]), fit[2])
    held_b = (held[0], bilinear_eta(held_data[0], held[1], held[2]), held[2])
    linear = prediction_floor.floor(fit_b, held_b, 1, mean, std, ridge=1e-12)
    dependent = prediction_floor.floor(fit_b, held_b, 1, mean, std, ridge=1e-12,
                                       state_dependent=True)
    assert float(linear[0]) > 0.1 and float(dependent[0]) < 1e-12
