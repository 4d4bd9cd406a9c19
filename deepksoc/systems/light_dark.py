"""Light-dark navigation (Platt, Tedrake, Kaelbling & Lozano-Pérez, RSS 2010).

A planar single integrator x⁺ = x + u + w observed as y = x + v, with measurement noise that
falls off near a light at x₁ = light: Σv(x) = (slope·(light − x₁)² + floor)·I₂. Regulated to
the origin, in the dark, the vehicle learns where it is only by visiting the light: the
measurement noise is state dependent (:meth:`~deepksoc.systems.base.System.measurement_cov_at`).
"""

from __future__ import annotations

import torch
from torch import Tensor

from deepksoc import checks
from deepksoc.errors import ConfigError
from deepksoc.systems.base import System


class LightDarkSystem(System):
    """Light-dark single integrator in the plane; analytic Jacobians.

    Args:
        light: x₁ of the light.
        slope, floor: Σv(x) = (slope·(light − x₁)² + floor)·I₂; floor > 0 keeps it definite.
        process_var: Σw = process_var·I₂.
        initial_mean, initial_var: prior x₀ ~ N(initial_mean, initial_var·I₂).
        informative_var: ``informative(x)`` marks the states whose measurement variance per
            axis is at most this.
    """

    def __init__(self, *, name: str, light: float, slope: float, floor: float,
                 process_var: float, initial_mean, initial_var: float, informative_var: float,
                 dtype: torch.dtype = torch.float64):
        for key, value in (("slope", slope), ("floor", floor), ("informative_var", informative_var)):
            checks.finite_number(f"system '{name}': {key}", value, minimum=0.0)
        if not floor > 0:
            raise ConfigError(f"system '{name}': floor must be > 0 (Σv must stay positive "
                              f"definite at the light), got {floor!r}")
        super().__init__(
            name=name, state_dim=2, input_dim=2, output_dim=2,
            process_cov=torch.eye(2, dtype=dtype) * float(process_var),
            measurement_cov=torch.eye(2, dtype=dtype) * float(floor),
            initial_mean=initial_mean,
            initial_cov=torch.eye(2, dtype=dtype) * float(initial_var),
            dtype=dtype,
        )
        self.light, self.slope, self.floor = float(light), float(slope), float(floor)
        self.informative_var = float(informative_var)

    def f(self, x: Tensor, u: Tensor) -> Tensor:
        return x + u

    def h(self, x: Tensor, u: Tensor) -> Tensor:
        return x

    def f_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        return [x[0] + u[:, 0], x[1] + u[:, 1]]

    def h_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        return [x[0], x[1]]

    def measurement_var(self, x: Tensor) -> Tensor:
        """The per-axis measurement variance at x (B, n) -> (B,)."""
        return self.slope * (self.light - x[..., 0]) ** 2 + self.floor

    def measurement_cov_at(self, x: Tensor, u: Tensor) -> Tensor:
        eye = torch.eye(2, dtype=x.dtype, device=x.device)
        return self.measurement_var(x)[:, None, None] * eye

    def jac_f(self, x: Tensor, u: Tensor) -> Tensor:
        return torch.eye(2, dtype=x.dtype).expand(x.shape[0], 2, 2)

    def jac_f_u(self, x: Tensor, u: Tensor) -> Tensor:
        return torch.eye(2, dtype=x.dtype).expand(x.shape[0], 2, 2)

    def jac_h(self, x: Tensor, u: Tensor) -> Tensor:
        return torch.eye(2, dtype=x.dtype).expand(x.shape[0], 2, 2)

    def informative(self, x: Tensor) -> Tensor:
        return self.measurement_var(x) <= self.informative_var

    def params(self):
        out = super().params()
        out.update(light=self.light, slope=self.slope, floor=self.floor,
                   informative_var=self.informative_var)
        return out
