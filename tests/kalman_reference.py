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
