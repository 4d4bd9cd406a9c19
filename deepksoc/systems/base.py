"""The plant interface: x+ = f(x, u) + w, y = h(x, u) + v (eq. 1).

A system is a plain object holding its noise covariances and prior, with
batched ``f`` and ``h``. Jacobians default to ``torch.func`` autodiff; a system
may override ``jac_f`` / ``jac_h`` with analytic ones (faster, and exact where
autodiff of a kink picks a side). The measurement noise may depend on the state:
a system that overrides ``measurement_cov_at`` has y = h(x, u) + v with
v ~ N(0, Σv(x, u)), and every filter, the plant and the particle filter use it.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Mapping, Sequence
from enum import Enum
from typing import Any

import numpy as np
import torch
from torch import Tensor

from deepksoc import checks
from deepksoc.errors import ConfigError, SystemDefinitionError


class System:
    """Base class of every plant.

    Subclasses implement ``f(x, u) -> (B, n)`` and ``h(x, u) -> (B, p)`` for
    x (B, n), u (B, m), call ``super().__init__`` with the noise and prior, and
    optionally override ``jac_f``, ``jac_h`` and ``informative``.

    Args:
        name: registry name (written into dataset metadata).
        state_dim, input_dim, output_dim: n, m, p.
        process_cov: Σw (n, n), positive definite (Assumption 1).
        measurement_cov: Σv (p, p), positive definite: the measurement noise, or, for a
            system that overrides ``measurement_cov_at``, its least value (recorded only).
        initial_mean: x_{0|-1} (n,).
        initial_cov: Σ_{0|-1} (n, n), positive definite.
        dtype: float64 by default: filtering and design are done in double.

    A system's identity (what a dataset, model or checkpoint records and a later step compares,
    :meth:`params`) includes every argument its class was constructed with, recorded by the
    constructor itself: a subclass lists nothing.
    """

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "__init__" in cls.__dict__:
            cls.__init__ = _recording_arguments(cls.__dict__["__init__"])

    def __init__(
        self,
        *,
        name: str,
        state_dim: int,
        input_dim: int,
        output_dim: int,
        process_cov,
        measurement_cov,
        initial_mean,
        initial_cov,
        dtype: torch.dtype = torch.float64,
    ):
        for key, dim in (("state_dim", state_dim), ("input_dim", input_dim),
                         ("output_dim", output_dim)):
            checks.positive_int(f"system '{name}': {key}", dim)
        self.name = name
        self.state_dim = state_dim
        self.input_dim = input_dim
        self.output_dim = output_dim
        self.dtype = dtype
        n, p = state_dim, output_dim
        self.process_cov = self._matrix("process_cov", process_cov, (n, n), spd=True)
        self.measurement_cov = self._matrix("measurement_cov", measurement_cov, (p, p), spd=True)
        self.initial_mean = self._matrix("initial_mean", initial_mean, (n,))
        self.initial_cov = self._matrix("initial_cov", initial_cov, (n, n), spd=True)

    # -- to implement -------------------------------------------------------------------------
    def f(self, x: Tensor, u: Tensor) -> Tensor:
        raise NotImplementedError

    def h(self, x: Tensor, u: Tensor) -> Tensor:
        raise NotImplementedError

    # -- optional -----------------------------------------------------------------------------
    def f_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        """f with the state as its n coordinates, each (B,), returning f's n coordinates: the
        form the compiled filter kernels call. The default stacks, calls ``f`` and splits; a
        system whose f is written coordinate by coordinate overrides it, so that the compiled
        step keeps no (B, n) temporary in memory (on CPU a stack is a buffer written out and
        read back, most of a fused step's time)."""
        return list(self.f(_stack_rows(x), u).unbind(-1))

    def h_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        """h coordinate by coordinate, as :meth:`f_rows`."""
        return list(self.h(_stack_rows(x), u).unbind(-1))

    def jac_f(self, x: Tensor, u: Tensor) -> Tensor:
        """∂f/∂x at (x, u): (B, n, n). Autodiff unless overridden."""
        return _batched_jacobian(self.f, x, u)

    def jac_h(self, x: Tensor, u: Tensor) -> Tensor:
        """∂h/∂x at (x, u): (B, p, n). Autodiff unless overridden."""
        return _batched_jacobian(self.h, x, u)

    def jac_f_u(self, x: Tensor, u: Tensor) -> Tensor:
        """∂f/∂u at (x, u): (B, n, m). Autodiff unless overridden."""
        return _batched_jacobian(lambda uu, xx: self.f(xx, uu), u, x)

    def measurement_cov_at(self, x: Tensor, u: Tensor) -> Tensor:
        """Σv(x, u): (B, p, p), positive definite, the covariance of v_k given x_k = x, u_k = u.

        The constant ``measurement_cov`` unless overridden. The plant draws v from it at the
        true state; the eKF evaluates it at x_{k|k-1}, the UKF averages it over its sigma
        points (exact for a Σv quadratic in x), the particle filter at every particle.
        """
        p = self.output_dim
        return self.measurement_cov.to(x).expand(x.shape[0], p, p)

    @property
    def state_dependent_noise(self) -> bool:
        """Whether Σv depends on (x, u), i.e. ``measurement_cov_at`` is overridden."""
        return type(self).measurement_cov_at is not System.measurement_cov_at

    def informative(self, x: Tensor) -> Tensor | None:
        """Boolean (B,) mask of states in the region the system calls well observed, or None."""
        return None

    def check_definition(self) -> None:
        """Try the system's own methods once on a probe batch (the prior's mean and its mean ±
        the prior's standard deviations, u = 0): ``f`` (B, n), ``h`` (B, p), ``jac_f`` (B, n, n),
        ``jac_h`` (B, p, n), ``jac_f_u`` (B, n, m) and ``measurement_cov_at`` (B, p, p), each a
        tensor of the system's dtype with finite values; :class:`SystemDefinitionError` naming
        the method, what it returned and what is expected. An exception a method raises itself
        is the method's own bug and propagates as it is, with its traceback."""
        n, m, p = self.state_dim, self.input_dim, self.output_dim
        spread = self.initial_cov.diagonal().sqrt()
        x = torch.stack([self.initial_mean, self.initial_mean + spread,
                         self.initial_mean - spread])
        u = torch.zeros(x.shape[0], m, dtype=self.dtype)
        b = x.shape[0]
        for method, shape in (("f", (b, n)), ("h", (b, p)), ("jac_f", (b, n, n)),
                              ("jac_h", (b, p, n)), ("jac_f_u", (b, n, m)),
                              ("measurement_cov_at", (b, p, p))):
            out = getattr(self, method)(x.clone(), u.clone())
            where = (f"system '{self.name}' ({type(self).__qualname__}): {method}(x, u) on a "
                     f"batch of {b} (x {tuple(x.shape)}, u {tuple(u.shape)})")
            if not isinstance(out, Tensor):
                raise SystemDefinitionError(f"{where} returned a {type(out).__name__}, expected a "
                                            f"torch.Tensor of shape {shape}")
            if tuple(out.shape) != shape:
                raise SystemDefinitionError(
                    f"{where} returned shape {tuple(out.shape)}, expected {shape} (n = {n} "
                    f"states, m = {m} inputs, p = {p} outputs: state_dim, input_dim and "
                    f"output_dim of its constructor)")
            if out.dtype != self.dtype:
                raise SystemDefinitionError(
                    f"{where} returned {out.dtype}, expected {self.dtype} (the dtype of x: "
                    f"build constants with dtype=x.dtype, or from x itself)")
            if not torch.isfinite(out).all():
                raise SystemDefinitionError(f"{where} returned NaN or inf at the prior's mean "
                                            f"or one standard deviation from it")

    def params(self) -> dict[str, Any]:
        """JSON-able description written into dataset metadata."""
        out = {
            "name": self.name,
            "class": f"{type(self).__module__}.{type(self).__qualname__}",
            "state_dim": self.state_dim,
            "input_dim": self.input_dim,
            "output_dim": self.output_dim,
            "process_cov": self.process_cov.tolist(),
            "measurement_cov": self.measurement_cov.tolist(),
            "initial_mean": self.initial_mean.tolist(),
            "initial_cov": self.initial_cov.tolist(),
        }
        if self.state_dependent_noise:  # only then: older records stay equal to current ones
            out["state_dependent_noise"] = True
        out["arguments"] = {k: _jsonable(v) for k, v in self.arguments.items()}
        return out

    @property
    def arguments(self) -> dict[str, Any]:
        """The arguments the outermost constructor was called with, defaults included."""
        return dict(self.__dict__.get("_arguments", {}))

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(name={self.name!r}, n={self.state_dim}, "
                f"m={self.input_dim}, p={self.output_dim})")

    # -- helpers for subclasses ---------------------------------------------------------------
    def _matrix(self, key: str, value, shape: tuple[int, ...], spd: bool = False) -> Tensor:
        """Read a configured array, check its shape (and positive definiteness), name the key."""
        label = f"system '{self.name}': {key}"
        t = checks.as_tensor(label, value, self.dtype)
        if t.dim() == 0 and len(shape) == 2 and shape[0] == shape[1]:
            t = t * torch.eye(shape[0], dtype=self.dtype)  # a scalar variance means s * I
        if tuple(t.shape) != shape:
            raise ConfigError(f"{label}: expected shape {shape}, got {tuple(t.shape)}")
        checks.finite(label, t)
        if spd:
            checks.spd_matrix(label, t)
        return t


def _stack_rows(rows: list[Tensor]) -> Tensor:
    # stacked on a leading dim and viewed batch first: each coordinate stays one contiguous row
    return torch.stack(rows, 0).T


def _batched_jacobian(fn, x: Tensor, u: Tensor) -> Tensor:
    def single(xi: Tensor, ui: Tensor) -> Tensor:
        return fn(xi.unsqueeze(0), ui.unsqueeze(0)).squeeze(0)

    return torch.func.vmap(torch.func.jacrev(single, argnums=0))(x, u)


def _recording_arguments(init):
    """``init`` that first records its arguments on the instance, when it is the outermost
    constructor called (a subclass's ``super().__init__`` records nothing more)."""
    signature = inspect.signature(init)

    @functools.wraps(init)
    def recording(self, *args, **kwargs):
        if "_arguments" not in self.__dict__:
            bound = signature.bind(self, *args, **kwargs)
            bound.apply_defaults()
            arguments = {}
            for name, value in list(bound.arguments.items())[1:]:
                kind = signature.parameters[name].kind
                if kind is inspect.Parameter.VAR_KEYWORD:
                    arguments.update(value)
                elif kind is inspect.Parameter.VAR_POSITIONAL:
                    arguments[name] = list(value)
                else:
                    arguments[name] = value
            self.__dict__["_arguments"] = arguments
        init(self, *args, **kwargs)

    return recording


def _jsonable(value):
    """A constructor argument as JSON: arrays as nested lists, an object that has no JSON form
    by its type's name (its identity is then its type)."""
    if isinstance(value, (Tensor, np.ndarray)):
        return value.tolist()
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, torch.dtype):
        return str(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, Sequence):
        return [_jsonable(v) for v in value]
    return f"<{type(value).__module__}.{type(value).__qualname__}>"
