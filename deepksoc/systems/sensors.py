"""The systems of the paper's authors' exploratory code (msramada/linearizing-uncertainty-for-
control), where observability depends on where the state is, so a controller has a reason to
move it:

* :class:`ScalarSensorSystem`: x⁺ = a·x + u + w, y = g(x) + v, with the *cubic* sensor
  g(x) = x³/``scale`` (flat, hence blind, near 0) or the *two-slope* sensor g(x) = ``slope_high``·x
  for x > ``kink``, ``slope_low``·x otherwise (better observed on the steep side);
* :class:`UnknownPoleSystem`: x₁⁺ = x₁x₂ + u + w₁, x₂⁺ = x₂ + w₂, y = two-slope(x₁) + v: an
  unknown pole x₂, learned only where x₁ is away from 0.

Analytic Jacobians; at the two-slope sensor's kink the eKF takes the slope of the side x̂ is on.
"""

from __future__ import annotations

import torch
from torch import Tensor

from deepksoc.errors import ConfigError
from deepksoc.systems.base import System

SENSORS = ("cubic", "two_slope")


def _two_slope(x: Tensor, kink: float, high: float, low: float) -> tuple[Tensor, Tensor]:
    """(g(x), g'(x))."""
    slope = torch.where(x > kink, torch.full_like(x, high), torch.full_like(x, low))
    return slope * x, slope


class ScalarSensorSystem(System):
    """x⁺ = a·x + u + w, y = g(x) + v (module docstring).

    Args:
        sensor: ``cubic`` or ``two_slope``; scale: the cubic's divisor; kink, slope_high,
            slope_low: the two-slope sensor's.
        pole: a. process_var: Σw. measurement_var: Σv. initial_mean, initial_var: the prior.
    """

    def __init__(self, *, name: str, sensor: str, pole: float, process_var: float,
                 measurement_var: float, initial_mean: float, initial_var: float,
                 scale: float = 27.0, kink: float = -1.0, slope_high: float = 0.2,
                 slope_low: float = 0.5, dtype: torch.dtype = torch.float64):
        if sensor not in SENSORS:
            raise ConfigError(f"system '{name}': sensor must be one of {', '.join(SENSORS)}, "
                              f"got {sensor!r}")
        if sensor == "cubic" and not scale > 0:
            raise ConfigError(f"system '{name}': scale must be > 0, got {scale}")
        super().__init__(name=name, state_dim=1, input_dim=1, output_dim=1,
                         process_cov=[[float(process_var)]],
                         measurement_cov=[[float(measurement_var)]],
                         initial_mean=[float(initial_mean)], initial_cov=[[float(initial_var)]],
                         dtype=dtype)
        self.sensor, self.pole, self.scale = sensor, float(pole), float(scale)
        self.kink, self.high, self.low = float(kink), float(slope_high), float(slope_low)

    def _g(self, x: Tensor) -> tuple[Tensor, Tensor]:
        if self.sensor == "cubic":
            return x ** 3 / self.scale, 3 * x * x / self.scale
        return _two_slope(x, self.kink, self.high, self.low)

    def f(self, x: Tensor, u: Tensor) -> Tensor:
        return self.pole * x + u

    def h(self, x: Tensor, u: Tensor) -> Tensor:
        return self._g(x)[0]

    def f_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        return [self.pole * x[0] + u[:, 0]]

    def h_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        return [self._g(x[0])[0]]

    def jac_f(self, x: Tensor, u: Tensor) -> Tensor:
        return torch.full((x.shape[0], 1, 1), self.pole, dtype=x.dtype)

    def jac_f_u(self, x: Tensor, u: Tensor) -> Tensor:
        return torch.ones(x.shape[0], 1, 1, dtype=x.dtype)

    def jac_h(self, x: Tensor, u: Tensor) -> Tensor:
        return self._g(x)[1][:, :, None]


class UnknownPoleSystem(System):
    """x₁⁺ = x₁x₂ + u + w₁, x₂⁺ = x₂ + w₂, y = two-slope(x₁) + v (module docstring).

    Args:
        process_var: var w₁; pole_drift_var: var w₂ (> 0, Assumption 1; tiny: x₂ constant in
            all but name). measurement_var: Σv. initial_mean (x₁, x₂), initial_x_var,
            initial_pole_var: the prior. kink, slope_high, slope_low: the sensor's.
    """

    def __init__(self, *, name: str, process_var: float, pole_drift_var: float,
                 measurement_var: float, initial_mean, initial_x_var: float,
                 initial_pole_var: float, kink: float = -1.0, slope_high: float = 0.2,
                 slope_low: float = 0.5, dtype: torch.dtype = torch.float64):
        super().__init__(name=name, state_dim=2, input_dim=1, output_dim=1,
                         process_cov=torch.diag(torch.tensor(
                             [float(process_var), float(pole_drift_var)], dtype=dtype)),
                         measurement_cov=[[float(measurement_var)]], initial_mean=initial_mean,
                         initial_cov=torch.diag(torch.tensor(
                             [float(initial_x_var), float(initial_pole_var)], dtype=dtype)),
                         dtype=dtype)
        self.kink, self.high, self.low = float(kink), float(slope_high), float(slope_low)

    def f(self, x: Tensor, u: Tensor) -> Tensor:
        return torch.stack([x[:, 0] * x[:, 1] + u[:, 0], x[:, 1]], -1)

    def h(self, x: Tensor, u: Tensor) -> Tensor:
        return _two_slope(x[:, :1], self.kink, self.high, self.low)[0]

    def f_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        return [x[0] * x[1] + u[:, 0], x[1]]

    def h_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        return [_two_slope(x[0], self.kink, self.high, self.low)[0]]

    def jac_f(self, x: Tensor, u: Tensor) -> Tensor:
        out = torch.zeros(x.shape[0], 2, 2, dtype=x.dtype)
        out[:, 0, 0], out[:, 0, 1], out[:, 1, 1] = x[:, 1], x[:, 0], 1.0
        return out

    def jac_f_u(self, x: Tensor, u: Tensor) -> Tensor:
        out = torch.zeros(x.shape[0], 2, 1, dtype=x.dtype)
        out[:, 0, 0] = 1.0
        return out

    def jac_h(self, x: Tensor, u: Tensor) -> Tensor:
        slope = _two_slope(x[:, 0], self.kink, self.high, self.low)[1]
        return torch.stack([slope, torch.zeros_like(slope)], -1)[:, None, :]
