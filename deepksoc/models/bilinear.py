"""Bilinear DMD: Ψ⁺ = AΨ + Σ_j (b_j + N_jΨ) u_j with a fixed dictionary, fitted in closed form.

Where the input's effect depends on the belief (x̂⁺ = x̂ + b̂u on the unknown-gain plant), a
lifting linear in u can only average it; every control-affine system has a bilinear lifted
realisation where a linear one may not exist (Bruder, Fu & Vasudevan, RA-L 2021). The regressors
are [Ψ; u; Ψ ⊗ u] with the constant coordinate left out of the products (1·u_j is u_j again), and
the least squares, its scaling, ridge and rank check are the DMD's (:mod:`deepksoc.models.dmd`).
What no bilinear lifting holds is a term in u² (the covariance's Σ⁺ₓₓ = … + u²Σ_bb there): it is
fitted by its best bilinear part, and the read-outs see only that.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from deepksoc.errors import ShapeError
from deepksoc.models.dmd import (
    DMDFit,
    DMDModel,
    checked_transitions,
    least_squares,
    regressor_names,
    transitions,
)


class BilinearDMDModel(DMDModel):
    """A DMD dictionary with a bilinear input term: ``N`` (m, Nψ, Nψ)."""

    kind = "bilinear_dmd"

    def __init__(self, state_dim: int, input_dim: int, *, observables: Sequence[str],
                 constant: bool, A: Tensor | None = None, B: Tensor | None = None,
                 N: Tensor | None = None):
        super().__init__(state_dim, input_dim, observables=observables, constant=constant,
                         A=A, B=B)
        Np = self.lifted_dim
        self.register_buffer("_N", torch.zeros(input_dim, Np, Np, dtype=torch.float64)
                             if N is None else N)
        if self._N.shape != (input_dim, Np, Np):
            raise ShapeError(f"bilinear DMD model: N {tuple(self._N.shape)} does not match "
                             f"({input_dim}, {Np}, {Np})")
        # the data's mean Ψ: where a stationary read-out freezes B(Ψ) (set by the fit)
        self.register_buffer("_psi_mean", torch.zeros(Np, dtype=torch.float64))

    @property
    def N(self) -> Tensor:
        return self._N

    @property
    def frozen_point(self) -> Tensor:
        return self._psi_mean


def fit_bilinear_dmd(eta: Tensor, u: Tensor, *, observables: Sequence[str], constant: bool,
                     ridge: float, scale: bool) -> BilinearDMDModel:
    """Fit (A, B, N) by least squares over every transition in ``eta`` (K, T+1, d), ``u``
    (K, T, m); the settings are :func:`~deepksoc.models.fit_dmd`'s (``conf/model/bilinear_dmd.yaml``).

    Raises:
        ShapeError / NonFiniteError on bad arrays; ConfigError naming the regressors
        ([Ψ; u; Ψ⊗u]) the data do not excite, without ridge.
    """
    eta, u, n, m = checked_transitions(eta, u, ridge)
    model = BilinearDMDModel(n, m, observables=list(observables), constant=constant)
    X, Y, U = transitions(model, eta, u)
    Np = X.shape[1]
    c = model.constant_index
    moved = [i for i in range(Np) if i != c]  # the products Ψ_i u_j; 1·u_j is u_j already
    products = (X[:, moved, None] * U[:, None, :]).reshape(X.shape[0], -1)  # (i, j) row-major
    names = regressor_names(Np, m) + [f"Ψ[{i}]·u[{j}]" for i in moved for j in range(m)]
    W = least_squares(np.concatenate([X, U, products], 1), Y, names, c, ridge=ridge,
                      scale=scale, what="bilinear DMD")
    N = np.zeros((m, Np, Np))
    N[:, :, moved] = W[:, Np + m:].reshape(Np, len(moved), m).transpose(2, 0, 1)
    model._A.copy_(torch.from_numpy(W[:, :Np]))
    model._B.copy_(torch.from_numpy(W[:, Np:Np + m]))
    model._N.copy_(torch.from_numpy(N))
    model._psi_mean.copy_(torch.from_numpy(X.mean(0)))
    return model


class BilinearDMDFit(DMDFit):
    """``conf/model/bilinear_dmd.yaml``'s fit: :func:`fit_bilinear_dmd` with these settings."""

    kind = "bilinear_dmd"

    def __call__(self, eta: Tensor, u: Tensor) -> BilinearDMDModel:
        return fit_bilinear_dmd(eta, u, **self.settings())
