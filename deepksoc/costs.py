"""Cost weights: the state/input weights of the configs and the lifted weight 𝒬 of the design.

The wide-sense cost (eq. 4) xᵀQx + w·tr(QΣ) + uᵀRu is a quadratic form in η (§III-D):
ηᵀQ**η = xᵀQx + w·tr(QΣ) with Q** = :func:`deepksoc.info_state.cost_weight`. On a lifted
model Ψ = [η, ...] the design weights Ψ with 𝒬 = blkdiag(Q**, 0) (``paper``), or with w·I on
vech(L) only (``reference``: the authors' code, which minimises tr Σ + uᵀRu and never
penalises the state; docs/paper-notes.md).
"""

from __future__ import annotations

from enum import Enum

import torch
from torch import Tensor

from deepksoc import checks, info_state
from deepksoc.errors import ConfigError, ShapeError


class Weighting(str, Enum):
    """Which lifted cost the design minimises (``design.weighting``)."""

    paper = "paper"
    reference = "reference"


def weight_matrix(name: str, value, size: int, definite: bool = False) -> Tensor:
    """A cost weight from config: None or 'identity' -> I, a scalar -> s·I, else a (size, size)
    matrix; checked symmetric and positive semi-definite (definite: positive definite), with
    ``name`` (the config key, e.g. ``eval.Q``) in the message."""
    if value is None or (isinstance(value, str) and value == "identity"):
        return torch.eye(size, dtype=torch.float64)
    t = checks.as_tensor(name, value, torch.float64)
    if t.dim() == 0:
        t = t * torch.eye(size, dtype=torch.float64)
    if t.shape != (size, size):
        raise ShapeError(f"{name}: expected shape ({size}, {size}), got {tuple(t.shape)}")
    (checks.spd_matrix if definite else checks.psd_matrix)(name, t)
    return t


def weighting_of(value) -> Weighting:
    """A :class:`Weighting` from its name (or itself); ConfigError naming ``design.weighting``."""
    try:
        return Weighting(getattr(value, "value", value))
    except ValueError:
        raise ConfigError(f"design.weighting must be 'paper' or 'reference', got {value!r}") from None


def cost_matrices(model, weighting: Weighting | str, Q, R, uncertainty_weight: float):
    """(𝒬 (N, N), R (m, m)) for a lifted model.

    weighting: 'paper' — blkdiag(Q**, 0) with Q** = blkdiag(Q, w·Q_1, ..., w·Q_n);
               'reference' — w·I on vech(L) only (the authors' code), 0 elsewhere.
    Q, R: the state and input weights (None or 'identity': I); checked as ``design.Q``/``design.R``.
    """
    weighting = weighting_of(weighting)
    n, N = model.state_dim, model.lifted_dim
    Qx = weight_matrix("design.Q", Q, n)
    Rm = weight_matrix("design.R", R, model.input_dim, definite=True)
    d = info_state.eta_dim(n)
    if weighting is Weighting.paper:
        block = info_state.cost_weight(Qx, uncertainty_weight)
    else:
        if not uncertainty_weight >= 0:
            raise ConfigError(f"uncertainty_weight must be >= 0, got {uncertainty_weight}")
        block = torch.block_diag(torch.zeros(n, n, dtype=torch.float64),
                                 uncertainty_weight * torch.eye(d - n, dtype=torch.float64))
    Qpsi = torch.zeros(N, N, dtype=torch.float64)
    Qpsi[:d, :d] = block
    return Qpsi, Rm
