"""Linear-Gaussian plant x+ = A x + B u + w, y = C x + D u + v: the Kalman-filter oracle."""

from __future__ import annotations

import torch
from torch import Tensor

from deepksoc import _linalg
from deepksoc.systems.base import System


class LinearSystem(System):
    """Linear system with configurable matrices; on it the eKF is the exact Kalman filter.

    Args:
        A (n, n), B (n, m), C (p, n), D (p, m) or None for zero.
        process_cov (n, n), measurement_cov (p, p), initial_mean (n,), initial_cov (n, n).
        informative_threshold: optional; if set, ``informative(x)`` is ``sum(x) >= threshold``.
    """

    def __init__(
        self,
        A,
        B,
        C,
        process_cov,
        measurement_cov,
        initial_mean=None,
        initial_cov=None,
        D=None,
        name: str = "linear",
        informative_threshold: float | None = None,
        dtype: torch.dtype = torch.float64,
    ):
        a = torch.as_tensor(A, dtype=dtype)
        b = torch.as_tensor(B, dtype=dtype)
        c = torch.as_tensor(C, dtype=dtype)
        n = a.shape[0] if a.dim() == 2 else 0
        m = b.shape[1] if b.dim() == 2 else 0
        p = c.shape[0] if c.dim() == 2 else 0
        super().__init__(
            name=name, state_dim=n, input_dim=m, output_dim=p,
            process_cov=process_cov, measurement_cov=measurement_cov,
            initial_mean=torch.zeros(n, dtype=dtype) if initial_mean is None else initial_mean,
            initial_cov=torch.eye(n, dtype=dtype) if initial_cov is None else initial_cov,
            dtype=dtype,
        )
        self.A = self._matrix("A", A, (n, n))
        self.B = self._matrix("B", B, (n, m))
        self.C = self._matrix("C", C, (p, n))
        self.D = self._matrix("D", torch.zeros(p, m) if D is None else D, (p, m))
        self.informative_threshold = informative_threshold

    def f(self, x: Tensor, u: Tensor) -> Tensor:
        return _linalg.mv(self.A, x) + _linalg.mv(self.B, u)

    def h(self, x: Tensor, u: Tensor) -> Tensor:
        return _linalg.mv(self.C, x) + _linalg.mv(self.D, u)

    def f_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        bu = _linalg.mv_rows(self.B, list(u.unbind(-1)))
        return [ax + b for ax, b in zip(_linalg.mv_rows(self.A, x), bu)]

    def h_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        du = _linalg.mv_rows(self.D, list(u.unbind(-1)))
        return [cx + d for cx, d in zip(_linalg.mv_rows(self.C, x), du)]

    def jac_f(self, x: Tensor, u: Tensor) -> Tensor:
        return self.A.expand(x.shape[0], *self.A.shape)

    def jac_f_u(self, x: Tensor, u: Tensor) -> Tensor:
        return self.B.expand(x.shape[0], *self.B.shape)

    def jac_h(self, x: Tensor, u: Tensor) -> Tensor:
        return self.C.expand(x.shape[0], *self.C.shape)

    def informative(self, x: Tensor) -> Tensor | None:
        if self.informative_threshold is None:
            return None
        return x.sum(-1) >= self.informative_threshold

    def params(self):
        out = super().params()
        out.update(A=self.A.tolist(), B=self.B.tolist(), C=self.C.tolist(), D=self.D.tolist())
        return out
