"""The textbook Kalman filter in numpy, one trajectory at a time: the tests' oracle."""

import numpy as np


def kalman_predictor(A, B, C, D, W, V, x0, P0, us, ys):
    """One-step-ahead predictor: returns x_{k|k-1}, P_{k|k-1} for k = 0..T (lists)."""
    x, P = np.array(x0, float), np.array(P0, float)
    xs, Ps = [x.copy()], [P.copy()]
    for u, y in zip(us, ys):
        S = C @ P @ C.T + V
        K = P @ C.T @ np.linalg.inv(S)
        x = x + K @ (y - C @ x - D @ u)
        P = (np.eye(len(x)) - K @ C) @ P
        x = A @ x + B @ u
        P = A @ P @ A.T + W
        xs.append(x.copy())
        Ps.append(P.copy())
    return xs, Ps


def random_filter_problem(sys, seed: int, T: int, B: int = 3):
    """(mean0 (B, n), random SPD cov0 (B, n, n), us (B, T, m), ys (B, T, p)) for a linear system."""
    import torch

    n, m, p = sys.state_dim, sys.input_dim, sys.output_dim
    g = torch.Generator().manual_seed(seed)
    M = torch.randn(B, n, n, generator=g, dtype=torch.float64)
    cov0 = M @ M.transpose(1, 2) + 0.1 * torch.eye(n, dtype=torch.float64)
    mean0 = torch.randn(B, n, generator=g, dtype=torch.float64)
    us = torch.randn(B, T, m, generator=g, dtype=torch.float64)
    ys = torch.randn(B, T, p, generator=g, dtype=torch.float64)
    return mean0, cov0, us, ys


def assert_final_step_is_kalman(sys, problem, mean, cov, rtol: float) -> None:
    """The filter's (mean, cov) after every step of ``problem`` equal the Kalman predictor's."""
    mean0, cov0, us, ys = (t.numpy() for t in problem)
    a = [t.numpy() for t in (sys.A, sys.B, sys.C, sys.D, sys.process_cov, sys.measurement_cov)]
    for b in range(mean0.shape[0]):
        xs, Ps = kalman_predictor(*a, mean0[b], cov0[b], us[b], ys[b])
        scale = max(1.0, np.abs(Ps[-1]).max())
        np.testing.assert_allclose(cov[b].numpy(), Ps[-1], rtol=rtol, atol=0.1 * rtol * scale)
        np.testing.assert_allclose(mean[b].numpy(), xs[-1], rtol=rtol,
                                   atol=rtol * max(1.0, np.abs(xs[-1]).max()))
