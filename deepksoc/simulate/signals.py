"""Input signals and initial-condition distributions of the CE datasets (built by ``_target_``).

Each takes its settings without defaults: the data configs (``conf/data/*.yaml``) are their
one home. Samplers draw from an explicit ``torch.Generator``, in the order the recipes call them,
in the system's dtype and sizes: an input signal as ``sample(system, n_traj, horizon,
generator)`` -> (N, T, m), an initial mean or covariance as ``sample(system, n_traj,
generator)`` -> (N, n) or (N, n, n).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from deepksoc import checks
from deepksoc.errors import ConfigError
from deepksoc.systems.base import System


class GaussianInput:
    """White Gaussian input u_k ~ N(mean, std²), independent over time and entries."""

    def __init__(self, *, std: float, mean: float):
        if not std >= 0:
            raise ConfigError(f"input.std must be >= 0, got {std}")
        self.std, self.mean = float(std), float(mean)

    def sample(self, system: System, n_traj: int, horizon: int, generator) -> Tensor:
        z = torch.randn(n_traj, horizon, system.input_dim, generator=generator, dtype=system.dtype)
        return self.mean + self.std * z


class UniformInput:
    """White uniform input u_k ~ U(low, high)."""

    def __init__(self, *, low: float, high: float):
        if not high > low:
            raise ConfigError(f"input: need high > low, got low={low}, high={high}")
        self.low, self.high = float(low), float(high)

    def sample(self, system: System, n_traj: int, horizon: int, generator) -> Tensor:
        r = torch.rand(n_traj, horizon, system.input_dim, generator=generator, dtype=system.dtype)
        return self.low + (self.high - self.low) * r


class GaussianMean:
    """Initial means x0 ~ N(mean, diag(std²)); ``mean`` and ``std`` each a scalar or a
    length-n list (a spread per coordinate: the unknown pole's estimate x̂2 narrower than x̂1)."""

    def __init__(self, *, std: float | list[float], mean: float | list[float]):
        spread = list(std) if isinstance(std, Sequence) and not isinstance(std, str) else [std]
        if not spread or not all(isinstance(s, (int, float)) and s >= 0 for s in spread):
            raise ConfigError(f"initial_mean.std must be >= 0 (a number or one per state "
                              f"coordinate), got {std}")
        self.std = float(spread[0]) if len(spread) == 1 else [float(s) for s in spread]
        self.mean = mean

    def sample(self, system: System, n_traj: int, generator) -> Tensor:
        center = checks.as_tensor("initial_mean.mean", self.mean, system.dtype)
        std = checks.as_tensor("initial_mean.std", self.std, system.dtype)
        for name, value in (("mean", center), ("std", std)):
            if value.dim() > 1 or value.numel() not in (1, system.state_dim):
                raise ConfigError(f"initial_mean.{name} has {value.numel()} entries; give one "
                                  f"number or one per state coordinate ({system.state_dim})")
        z = torch.randn(n_traj, system.state_dim, generator=generator, dtype=system.dtype)
        return center + std * z


class DiagUniformCov:
    """Initial covariances Σ0 = diag(U(low, high)^n), the authors' diag(rand(3))."""

    def __init__(self, *, low: float, high: float):
        if not (0 <= low < high):
            raise ConfigError(f"initial_cov: need 0 <= low < high, got low={low}, high={high}")
        self.low, self.high = float(low), float(high)

    def sample(self, system: System, n_traj: int, generator) -> Tensor:
        d = self.low + (self.high - self.low) * torch.rand(
            n_traj, system.state_dim, generator=generator, dtype=system.dtype
        )
        return torch.diag_embed(d)


class ScaledPriorCov:
    """Initial covariances Σ0 = s · Σ_{0|-1} of the system, s ~ U(low, high) per trajectory."""

    def __init__(self, *, low: float, high: float):
        if not (0 < low <= high):
            raise ConfigError(f"initial_cov: need 0 < low <= high, got low={low}, high={high}")
        self.low, self.high = float(low), float(high)

    def sample(self, system: System, n_traj: int, generator) -> Tensor:
        s = self.low + (self.high - self.low) * torch.rand(n_traj, generator=generator,
                                                           dtype=system.dtype)
        return s[:, None, None] * system.initial_cov.to(system.dtype)


class ScaledInput:
    """An input signal times ``scale`` (held-out sets at other input amplitudes; 0: autonomous)."""

    def __init__(self, signal, scale: float):
        self.signal, self.scale = signal, float(scale)

    def sample(self, system: System, n_traj: int, horizon: int, generator) -> Tensor:
        return self.scale * self.signal.sample(system, n_traj, horizon, generator)
