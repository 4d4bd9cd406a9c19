"""The design step: LQR gains on a lifted model under the wide-sense cost (eq. 20), each checked.

Cost Σ_k Ψ_kᵀ 𝒬 Ψ_k + u_kᵀ R u_k with 𝒬 from :mod:`deepksoc.costs` (``paper``:
blkdiag(Q**, 0), ηᵀQ**η = xᵀQx + w·tr(QΣ); ``reference``: the authors' w·I on vech(L)).
:func:`design_lifted` reads (A, B) from any lifted model (DMD or deep, the same interface);
:func:`~deepksoc.design.lqr.lqr` solves and checks (the constant coordinate by the affine
split); :func:`ce_gain` is the plant's certainty-equivalence gain.

``python -m deepksoc.design`` (Hydra, :mod:`deepksoc.cli.design`) writes ``<model>.gain.pt``.
"""

from __future__ import annotations

import torch

from deepksoc.costs import Weighting, cost_matrices, weight_matrix, weighting_of
from deepksoc.design.lqr import MAX_GAIN, MAX_RICCATI, RICCATI_RTOL, LQRResult, lqr


def design_lifted(model, weighting: Weighting | str, Q, R, *, uncertainty_weight: float,
                  discount: float | None) -> LQRResult:
    """LQR gain K_Ψ for any lifted model (DMD or deep) under a cost configuration
    (``conf/design/*.yaml``: Q, R None or 'identity' for I)."""
    weighting = weighting_of(weighting)
    Qpsi, Rm = cost_matrices(model, weighting, Q, R, uncertainty_weight)
    with torch.no_grad():
        A, B = model.A.detach().double(), model.B.detach().double()
    result = lqr(A, B, Qpsi, Rm, constant_index=model.constant_index, discount=discount)
    result.report.update(weighting=weighting.value, uncertainty_weight=uncertainty_weight)
    return result


def from_config(model, c) -> LQRResult:
    """The gain of ``model`` under a design config ``c`` (a ``conf/design/*.yaml`` node, or the
    plain dict a gain file records)."""
    return design_lifted(model, c["weighting"], _plain(c["Q"]), _plain(c["R"]),
                         uncertainty_weight=float(c["uncertainty_weight"]), discount=c["discount"])


def _plain(value):
    from deepksoc.config import plain

    return plain(value)


def ce_gain(system, Q=None, R=None) -> LQRResult:
    """Certainty-equivalence LQR gain for the plant: u = −K x.

    Exact (A, B) for a linear f; otherwise the Jacobians of f at the prior mean x_{0|-1} and
    u = 0 (the certainty-equivalent guess before any measurement: for the unknown-gain plant,
    the prior gain; an origin with b = 0 would have no input authority).
    """
    n, m = system.state_dim, system.input_dim
    x0 = system.initial_mean[None]
    u0 = torch.zeros(1, m, dtype=system.dtype)
    A = system.jac_f(x0, u0)[0]
    B = system.jac_f_u(x0, u0)[0]
    return lqr(A, B, weight_matrix("Q", Q, n), weight_matrix("R", R, m, definite=True))


__all__ = ["lqr", "LQRResult", "design_lifted", "from_config", "ce_gain", "cost_matrices", "weight_matrix",
           "Weighting", "MAX_GAIN", "MAX_RICCATI", "RICCATI_RTOL"]
