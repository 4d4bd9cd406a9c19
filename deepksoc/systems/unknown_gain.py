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

from deepksoc.errors import ConfigError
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


class UnknownPoleGainSystem(System):
    """y⁺ = a·y + b·u + e with both the pole a and the gain b unknown, a⁺ = a + w_a,
    b⁺ = b + w_b, y measured: state (y, a, b), belief three means and six covariance entries —
    past the reach of a grid DP over the belief (Åström–Helmersson's problem with the pole
    learnt too: a probe teaches b, any y ≠ 0 teaches a).

    Args:
        process_var: variance of e; pole_drift_var, gain_drift_var: of w_a, w_b (both > 0, a
            tiny value being constant in all but name).
        measurement_var: Σv.
        initial_mean: prior mean of (y₀, a, b); initial_x_var: y₀'s variance;
            initial_param_cov: the 2×2 prior covariance of (a, b).
    """

    def __init__(self, *, name: str, process_var: float, pole_drift_var: float,
                 gain_drift_var: float, measurement_var: float, initial_mean,
                 initial_x_var: float, initial_param_cov, dtype: torch.dtype = torch.float64):
        param = torch.as_tensor(initial_param_cov, dtype=dtype)
        if param.shape != (2, 2):
            raise ConfigError(f"system {name}: initial_param_cov is the 2×2 covariance of "
                              f"(a, b), got shape {tuple(param.shape)}")
        cov = torch.zeros(3, 3, dtype=dtype)
        cov[0, 0] = float(initial_x_var)
        cov[1:, 1:] = param
        super().__init__(
            name=name, state_dim=3, input_dim=1, output_dim=1,
            process_cov=torch.diag(torch.tensor(
                [float(process_var), float(pole_drift_var), float(gain_drift_var)], dtype=dtype)),
            measurement_cov=[[float(measurement_var)]],
            initial_mean=initial_mean, initial_cov=cov, dtype=dtype,
        )

    def f(self, x: Tensor, u: Tensor) -> Tensor:
        return torch.stack([x[:, 1] * x[:, 0] + x[:, 2] * u[:, 0], x[:, 1], x[:, 2]], -1)

    def h(self, x: Tensor, u: Tensor) -> Tensor:
        return x[:, :1]

    def f_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        return [x[1] * x[0] + x[2] * u[:, 0], x[1], x[2]]

    def h_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        return [x[0]]

    def jac_f(self, x: Tensor, u: Tensor) -> Tensor:
        out = torch.zeros(x.shape[0], 3, 3, dtype=x.dtype)
        out[:, 0, 0] = x[:, 1]
        out[:, 0, 1] = x[:, 0]
        out[:, 0, 2] = u[:, 0]
        out[:, 1, 1] = 1.0
        out[:, 2, 2] = 1.0
        return out

    def jac_f_u(self, x: Tensor, u: Tensor) -> Tensor:
        zero = torch.zeros_like(x[:, 2])
        return torch.stack([x[:, 2], zero, zero], -1)[:, :, None]

    def jac_h(self, x: Tensor, u: Tensor) -> Tensor:
        return torch.tensor([[1.0, 0.0, 0.0]], dtype=x.dtype).expand(x.shape[0], 1, 3)
