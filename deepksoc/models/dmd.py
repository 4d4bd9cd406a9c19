"""Linear DMD / eDMD with a fixed dictionary, fitted in closed form (eq. 19).

Ψ(η) = [η, φ_1(η), ..., 1]: η first (so C = [I 0]), then the configured extra
observables, then the constant. [A, B] solves

    min ‖Ψ⁺ − AΨ⁻ − BU‖_F² + ridge·‖[A B]‖_F²

over all transitions of all trajectories. Features are scaled to unit RMS before
the solve (the authors scale rows by their means) — this changes nothing in exact
arithmetic without ridge, but keeps the least-squares problem well conditioned;
the fitted matrices are mapped back to the unscaled coordinates. The constant's
row of [A B] is set to [e_const, 0] exactly instead of being fitted.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
from torch import Tensor

from deepksoc import checks, info_state
from deepksoc.errors import ConfigError, ShapeError
from deepksoc.models.lifted import LiftedModel

# name -> (feature map on η, number of features for eta dimension d)
OBSERVABLES = {
    "elu": (lambda eta: torch.nn.functional.elu(eta), lambda d: d),
    "elu_neg": (lambda eta: torch.nn.functional.elu(-eta), lambda d: d),
    "square": (lambda eta: eta * eta, lambda d: d),
    "poly2": (
        lambda eta: torch.stack(
            [eta[..., i] * eta[..., j] for i in range(eta.shape[-1]) for j in range(i, eta.shape[-1])],
            -1,
        ),
        lambda d: d * (d + 1) // 2,
    ),
}


class DMDModel(LiftedModel):
    """Lifted model with a fixed dictionary: [η, extra observables..., 1 (optional)]."""

    kind = "dmd"

    def __init__(self, state_dim: int, input_dim: int, *, observables: Sequence[str],
                 constant: bool, A: Tensor | None = None, B: Tensor | None = None):
        super().__init__(state_dim, input_dim)
        unknown = [o for o in observables if o not in OBSERVABLES]
        if unknown:
            raise ConfigError(
                f"model.observables: unknown {unknown}; choose from {sorted(OBSERVABLES)}"
            )
        self.observables = list(observables)
        self.constant = bool(constant)
        N = self.eta_dim + sum(OBSERVABLES[o][1](self.eta_dim) for o in self.observables)
        N += int(self.constant)
        self.register_buffer("_A", torch.zeros(N, N, dtype=torch.float64) if A is None else A)
        self.register_buffer("_B", torch.zeros(N, input_dim, dtype=torch.float64) if B is None else B)
        if self._A.shape != (N, N) or self._B.shape != (N, input_dim):
            raise ShapeError(
                f"DMD model: A {tuple(self._A.shape)} / B {tuple(self._B.shape)} do not match "
                f"the dictionary size {N} and input dimension {input_dim}"
            )

    @property
    def A(self) -> Tensor:
        return self._A

    @property
    def B(self) -> Tensor:
        return self._B

    @property
    def constant_index(self) -> int | None:
        return self.lifted_dim - 1 if self.constant else None

    def encode(self, eta: Tensor) -> Tensor:
        self.check_eta(eta)
        parts = [eta] + [OBSERVABLES[o][0](eta) for o in self.observables]
        if self.constant:
            parts.append(torch.ones_like(eta[..., :1]))
        return torch.cat(parts, -1)

    def hparams(self) -> dict:
        return {"state_dim": self.state_dim, "input_dim": self.input_dim,
                "observables": list(self.observables), "constant": self.constant}


ZERO_RMS = 1e-12  # a regressor with an RMS this far below the largest is taken as zero
# The ridge that makes the least squares well posed where the data leave a direction of η
# unexcited (light-dark's Σ stays diagonal: a Cholesky entry is identically zero), small enough
# to leave every excited row as plain least squares fits it: the deep model's DMD start and the
# comparisons' fits use it.
WELL_POSED_RIDGE = 1e-9


def regressor_names(Np: int, m: int) -> list[str]:
    """The names of the regressors [Ψ; u], for the messages that refuse a fit."""
    return [f"Ψ[{i}]" for i in range(Np)] + [f"u[{j}]" for j in range(m)]


def least_squares(Z: np.ndarray, Y: np.ndarray, names: list[str], c: int | None, *, ridge: float,
                  scale: bool, what: str) -> np.ndarray:
    """The rows of Ψ⁺ ≈ W Z (Z: samples × regressors named ``names``, Y: samples × Nψ), the
    constant's row ``c`` set to e_c exactly; returns W (Nψ, regressors) in unscaled units.

    Raises ConfigError naming the regressors of a direction the data do not excite (without
    ridge): the largest entries of the null vector of the scaled regressors."""
    Np = Y.shape[1]
    fit_rows = [i for i in range(Np) if i != c]
    sz = np.sqrt((Z**2).mean(0)) if scale else np.ones(Z.shape[1])
    # a feature at rounding level (a Cholesky entry the filter keeps at zero, up to 1e-30) is
    # zero, not a direction to blow up to unit scale: left unscaled, the ridge pins its weight
    sz[sz <= ZERO_RMS * sz.max()] = 1.0
    Zs = Z / sz
    if ridge > 0:
        G = Zs.T @ Zs + ridge * Zs.shape[0] * np.eye(Zs.shape[1])
        W = np.linalg.solve(G, Zs.T @ Y[:, fit_rows]).T
    else:
        rank = np.linalg.matrix_rank(Zs)
        if rank < Zs.shape[1]:
            null = np.linalg.svd(Zs, full_matrices=False)[2][-1]
            involved = [names[i] for i in np.argsort(-np.abs(null))
                        if abs(null[i]) > 0.1 * np.abs(null).max()][:4]
            raise ConfigError(
                f"{what}: the regressors have rank {rank} < {Zs.shape[1]}: the data do not "
                f"excite every lifted direction (one involves {', '.join(involved)}: collinear or "
                f"zero regressors); "
                f"drop observables, add data or use model.ridge > 0"
            )
        W = np.linalg.lstsq(Zs, Y[:, fit_rows], rcond=None)[0].T
    W = W / sz  # back to unscaled regressors
    out = np.zeros((Np, Z.shape[1]))
    out[fit_rows] = W
    if c is not None:
        out[c, c] = 1.0  # the constant stays 1 and nothing moves it
    return out


def fit_dmd(
    eta: Tensor,
    u: Tensor,
    *,
    observables: Sequence[str],
    constant: bool,
    ridge: float,
    scale: bool,
) -> DMDModel:
    """Fit [A, B] by least squares over every transition in ``eta`` (N, T+1, d), ``u`` (N, T, m).

    The settings have no defaults: ``conf/model/dmd.yaml`` is their home (``observables=[]``,
    ``constant=True``, ``ridge=0``, ``scale=True`` is the paper's plain DMD, Ψ = [η; 1]).

    Args:
        observables: extra dictionary functions after η (names in ``OBSERVABLES``).
        constant: append the constant feature 1 (the paper's Ψ = [η; 1]).
        ridge: Tikhonov weight on [A B] (in the scaled coordinates); 0 is plain DMD.
        scale: scale features to unit RMS before solving (conditioning only).
    Raises:
        ShapeError / NonFiniteError on bad arrays; ConfigError if the regressors are
        rank deficient without ridge (the data do not excite every direction).
    """
    eta, u, n, m = checked_transitions(eta, u, ridge)
    model = DMDModel(n, m, observables=list(observables), constant=constant)
    X, Y, U = transitions(model, eta, u)
    Np = X.shape[1]
    AB = least_squares(np.concatenate([X, U], 1), Y, regressor_names(Np, m),
                       model.constant_index, ridge=ridge, scale=scale, what="DMD")
    model._A.copy_(torch.from_numpy(AB[:, :Np]))
    model._B.copy_(torch.from_numpy(AB[:, Np:]))
    return model


def checked_transitions(eta: Tensor, u: Tensor, ridge: float):
    """(eta, u) in float64 and the state and input dimensions, every array and ``ridge``
    checked (ShapeError, NonFiniteError, ConfigError)."""
    checks.shape("eta", eta, (None, None, None))
    N, T1, d = eta.shape
    n = info_state.state_dim_of(d)
    checks.shape("u", u, (N, T1 - 1, None))
    checks.finite("eta", eta)
    checks.finite("u", u)
    if T1 < 2:
        raise ShapeError("eta: need at least two time steps to fit a transition")
    if not ridge >= 0:
        raise ConfigError(f"model.ridge must be >= 0, got {ridge}")
    return eta.to(torch.float64), u.to(torch.float64), n, u.shape[-1]


def transitions(model, eta: Tensor, u: Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every transition's (Ψ_k, Ψ_{k+1}, u_k) as rows: (samples, Nψ), (samples, Nψ), (samples, m)."""
    with torch.no_grad():
        psi = model.encode(eta)  # (N, T+1, Nψ)
    Np = psi.shape[-1]
    return (psi[:, :-1].reshape(-1, Np).numpy(), psi[:, 1:].reshape(-1, Np).numpy(),
            u.reshape(-1, u.shape[-1]).numpy())


@dataclass(frozen=True)
class DMDFit:
    """A closed-form fit of a lifted model, as ``conf/model/dmd.yaml`` configures it (the fit
    step's models; the deep model is trained instead): ``DMDFit(...)(eta, u)`` is
    :func:`fit_dmd` with these settings."""

    observables: Sequence[str]
    constant: bool
    ridge: float
    scale: bool
    kind: ClassVar[str] = "dmd"  # what its files and the fit step call it

    def settings(self) -> dict:
        """The settings, as a model file records them."""
        return {"observables": list(self.observables), "constant": self.constant,
                "ridge": self.ridge, "scale": self.scale}

    def __call__(self, eta: Tensor, u: Tensor) -> DMDModel:
        return fit_dmd(eta, u, **self.settings())
