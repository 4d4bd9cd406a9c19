"""The numerical example of §IV: a stable linear plant seen through an ELU.

x+ = A x + B u + w,  y = ELU(x1 + x2 + x3 - 3) + v.

The output is informative only in the half-space H2 = {Σx ≥ 3}; for Σx << 3 the
ELU saturates at -1 and y carries no information about x. A good dual
controller kicks the state into H2 to learn it, against the pull of regulation.
"""

from __future__ import annotations

import torch
from torch import Tensor

from deepksoc import _linalg
from deepksoc.systems.base import System


class PaperSystem(System):
    """§IV's Hammerstein–Wiener plant, with analytic Jacobians.

    The settings have no defaults: ``conf/system/paper.yaml`` holds the paper's values
    (``systems.build("paper", process_var=0.1)`` builds it with an override).

    Args:
        A, B: the linear dynamics.
        process_var, measurement_var: Σw = process_var·I3, Σv = measurement_var
            (variances, as in the authors' code).
        initial_mean, initial_var: prior x0 ~ N(initial_mean, initial_var·I3).
        threshold: the 3 in ELU(Σx − 3).
    """

    def __init__(
        self,
        *,
        name: str,
        A,
        B,
        process_var: float,
        measurement_var: float,
        initial_mean,
        initial_var: float,
        threshold: float,
        dtype: torch.dtype = torch.float64,
    ):
        super().__init__(
            name=name, state_dim=3, input_dim=1, output_dim=1,
            process_cov=torch.eye(3, dtype=dtype) * float(process_var),
            measurement_cov=[[float(measurement_var)]],
            initial_mean=initial_mean,
            initial_cov=torch.eye(3, dtype=dtype) * float(initial_var),
            dtype=dtype,
        )
        self.A = self._matrix("A", A, (3, 3))
        self.B = self._matrix("B", B, (3, 1))
        self.threshold = float(threshold)

    def f(self, x: Tensor, u: Tensor) -> Tensor:
        return _linalg.mv(self.A, x) + _linalg.mv(self.B, u)

    def h(self, x: Tensor, u: Tensor) -> Tensor:
        return torch.nn.functional.elu(x.sum(-1, keepdim=True) - self.threshold)

    def f_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        bu = _linalg.mv_rows(self.B, [u[:, 0]])
        return [ax + b for ax, b in zip(_linalg.mv_rows(self.A, x), bu)]

    def h_rows(self, x: list[Tensor], u: Tensor) -> list[Tensor]:
        return [torch.nn.functional.elu(x[0] + x[1] + x[2] - self.threshold)]

    def jac_f(self, x: Tensor, u: Tensor) -> Tensor:
        return self.A.expand(x.shape[0], 3, 3)

    def jac_f_u(self, x: Tensor, u: Tensor) -> Tensor:
        return self.B.expand(x.shape[0], 3, 1)

    def jac_h(self, x: Tensor, u: Tensor) -> Tensor:
        s = x.sum(-1, keepdim=True) - self.threshold
        # ELU'(s) = 1 for s > 0, e^s otherwise; the same side autograd picks at s = 0.
        slope = torch.where(s > 0, torch.ones_like(s), torch.exp(s))
        return slope.unsqueeze(-1).expand(x.shape[0], 1, 3)

    def informative(self, x: Tensor) -> Tensor:
        return x.sum(-1) >= self.threshold

    def params(self):
        out = super().params()
        out.update(A=self.A.tolist(), B=self.B.tolist(), threshold=self.threshold)
        return out
