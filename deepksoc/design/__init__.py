"""The design step: gains on a lifted model under the wide-sense cost (eq. 20), each checked.

Cost Σ_k Ψ_kᵀ 𝒬 Ψ_k + u_kᵀ R u_k with 𝒬 from the :class:`~deepksoc.costs.Cost` (``paper``:
blkdiag(Q**, 0), ηᵀQ**η = xᵀQx + w·tr(QΣ); ``reference``: the authors' w·I on vech(L)).
:func:`lifted_gain` reads (A, B) from any lifted model (DMD or deep, the same interface);
:func:`~deepksoc.design.lqr.lqr` solves and checks (the constant coordinate by the affine
split); :func:`ce_gain` is the plant's certainty-equivalence gain. :mod:`deepksoc.design.readouts` holds
the other read-outs (``design.readout``: frozen-point, scheduled, finite-horizon) and
:mod:`deepksoc.design.batched` the batched Riccati solves the scheduled ones run at every step.

``python -m deepksoc.design`` (Hydra, :mod:`deepksoc.cli.design`) writes ``<model>.gain.pt``.
"""

from __future__ import annotations

import torch

from deepksoc.costs import Cost
from deepksoc.design import batched, readouts
from deepksoc.design.lqr import MAX_GAIN, MAX_RICCATI, RICCATI_RTOL, LQRResult, lqr


def lifted_gain(model, cost: Cost, *, discount: float | None) -> LQRResult:
    """LQR gain K_Ψ (u = −K_Ψ Ψ) for any lifted model (DMD, bilinear at its frozen point, deep)
    under ``cost``; ``discount`` γ (``design.discount``: None for the affine handling of the
    constant)."""
    return readouts.stationary(model, cost, discount=discount)


def ce_gain(system, cost: Cost) -> LQRResult:
    """Certainty-equivalence LQR gain for the plant under the cost's Q and R: u = −K x.

    Exact (A, B) for a linear f; otherwise the Jacobians of f at the prior mean x_{0|-1} and
    u = 0 (the certainty-equivalent guess before any measurement: for the unknown-gain plant,
    the prior gain; an origin with b = 0 would have no input authority).
    """
    m = system.input_dim
    x0 = system.initial_mean[None]
    u0 = torch.zeros(1, m, dtype=system.dtype)
    A = system.jac_f(x0, u0)[0]
    B = system.jac_f_u(x0, u0)[0]
    return lqr(A, B, cost.state_weight(system.state_dim), cost.input_weight(m))


__all__ = ["lqr", "LQRResult", "lifted_gain", "ce_gain", "readouts", "batched", "MAX_GAIN", "MAX_RICCATI",
           "RICCATI_RTOL"]
