"""The integrator with an unknown input gain (Åström & Wittenmark, *Adaptive Control*, the
classic dual-control problem).

State (x, b): x⁺ = x + b·u + w_x, b⁺ = b + w_b, y = x + v. The controller must learn b to
regulate x, and learns about b only through the inputs it applies: a large |u| reveals b and
risks a large error while b is uncertain. Unlike the paper's plant, u enters the covariance
dynamics (∂f/∂x = [[1, u], [0, 1]]), so Proposition 2 does not hold (docs/beyond-the-paper.md).

For a known input sequence the model is linear in (x, b): the eKF is then the exact Kalman
filter. ``gain_drift_var`` is the variance of w_b: Assumption 1 asks Σw to be positive
definite, and a slowly drifting gain keeps the problem stationary (b must be learned again and
again); a tiny value is b⁺ = b in all but name.
"""

from __future__ import annotations

import torch
from torch import Tensor

from deepksoc.systems.base import System


class UnknownGainSystem(System):
    """x⁺ = x + b·u + w, b⁺ = b + w_b, y = x + v; analytic Jacobians.

    Args:
        process_var: variance of w_x; gain_drift_var: variance of w_b (both > 0).
        measurement_var: Σv.
        initial_mean: prior mean of (x₀, b), e.g. [0, 1]; initial_x_var, initial_gain_var:
            its diagonal covariance.
    """

    def __init__(self, *, name: str, process_var: float, gain_drift_var: float,
                 measurement_var: float, initial_mean, initial_x_var: float,
                 initial_gain_var: float, dtype: torch.dtype = torch.float64):
        super().__init__(
            name=name, state_dim=2, input_dim=1, output_dim=1,
            process_cov=torch.diag(torch.tensor([float(process_var), float(gain_drift_var)],
                                                dtype=dtype)),
            measurement_cov=[[float(measurement_var)]],
            initial_mean=initial_mean,
            initial_cov=torch.diag(torch.tensor([float(initial_x_var), float(initial_gain_var)],
                                                dtype=dtype)),
            dtype=dtype,
        )

    def f(self, x: Tensor, u: Tensor) -> Tensor:
        return torch.stack([x[:, 0] + x[:, 1] * u[:, 0], x[:, 1]], -1)

    def h(self, x: Tensor, u: Tensor) -> Tensor:
        return x[:, :1]

    def f_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        return [x[0] + x[1] * u[:, 0], x[1]]

    def h_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        return [x[0]]

    def jac_f(self, x: Tensor, u: Tensor) -> Tensor:
        B = x.shape[0]
        out = torch.zeros(B, 2, 2, dtype=x.dtype)
        out[:, 0, 0] = 1.0
        out[:, 0, 1] = u[:, 0]
        out[:, 1, 1] = 1.0
        return out

    def jac_f_u(self, x: Tensor, u: Tensor) -> Tensor:
        return torch.stack([x[:, 1], torch.zeros_like(x[:, 1])], -1)[:, :, None]

    def jac_h(self, x: Tensor, u: Tensor) -> Tensor:
        return torch.tensor([[1.0, 0.0]], dtype=x.dtype).expand(x.shape[0], 1, 2)
