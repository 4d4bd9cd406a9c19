"""Feedback policies u = policy(x_{k|k-1}, Σ_{k|k-1}), batched: mean (B, n), cov (B, n, n) -> (B, m).

* :class:`CELQR` — certainty equivalence: u = −K x_{k|k-1}, K the plant's LQR gain.
* :class:`SOCLQR` — the paper's dual controller (Fig. 2): u = −K_Ψ Ψ(η'_k) with
  η'_k = M(x_{k|k-1}, Σ_{k|k-1}) from the real eKF.
* :class:`FullInformationLQR` — LQR on the true state: the floor no output-feedback
  policy can beat (the closed loop hands it the true state).
* :class:`ZeroInput` — u = 0, a yardstick.

:func:`load` turns a saved lifted model and its gain into an SOC-LQR policy in one call.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import Tensor

from deepksoc import checks, info_state
from deepksoc.errors import ModelFileError, ShapeError


class CELQR:
    """u = −K x_{k|k-1} (K: (m, n))."""

    name = "ce_lqr"

    def __init__(self, K: Tensor):
        self.K = torch.as_tensor(K, dtype=torch.float64)

    def __call__(self, mean: Tensor, cov: Tensor) -> Tensor:
        return -(mean @ self.K.T)


class FullInformationLQR:
    """u = −K x_k on the true state; ``closed_loop`` passes it ``true_state``."""

    name = "full_information"
    needs_true_state = True

    def __init__(self, K: Tensor):
        self.K = torch.as_tensor(K, dtype=torch.float64)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        if true_state is None:
            raise ShapeError("FullInformationLQR needs the true state (run it through closed_loop)")
        return -(true_state @ self.K.T)


class ZeroInput:
    name = "zero"

    def __init__(self, input_dim: int):
        self.input_dim = int(input_dim)

    def __call__(self, mean: Tensor, cov: Tensor) -> Tensor:
        return mean.new_zeros(mean.shape[0], self.input_dim)


class SOCLQR:
    """u = −K_Ψ Ψ(M(x_{k|k-1}, Σ_{k|k-1})) for a lifted model and its gain K_Ψ (m, N)."""

    name = "soc_lqr"

    def __init__(self, model, K: Tensor):
        self.model = model
        self.K = torch.as_tensor(K, dtype=torch.float64)
        if self.K.shape != (model.input_dim, model.lifted_dim):
            raise ShapeError(
                f"gain K has shape {tuple(self.K.shape)}, the model needs "
                f"({model.input_dim}, {model.lifted_dim})"
            )

    def __call__(self, mean: Tensor, cov: Tensor) -> Tensor:
        if mean.shape[-1] != self.model.state_dim:
            raise ShapeError(
                f"mean has state dimension {mean.shape[-1]}, the model was fitted for "
                f"{self.model.state_dim}"
            )
        eta = info_state.encode(mean, cov)
        with torch.no_grad():
            psi = self.model.encode(eta.to(self.K.dtype))
        return -(psi @ self.K.T)


def load(path: str | os.PathLike, gain: str | os.PathLike | None = None) -> SOCLQR:
    """SOC-LQR policy from a model file (or checkpoint) and the gain written beside it.

    Args:
        path: the model file; or a gain file (``*.gain.pt``), whose model is found beside it.
        gain: the gain file; ``<model stem>.gain.pt`` by default.
    """
    from deepksoc import models

    path = Path(path)
    if path.name.endswith(".gain.pt") and gain is None:
        gain = path
        blob = models.load_gain(gain)
        path = path.with_name(blob["model_file"])
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file or checkpoint")
    gain = models.gain_path_for(path) if gain is None else Path(gain)
    if not Path(gain).is_file():
        raise ModelFileError(
            f"{gain}: no gain beside model {path}; run the design step "
            f"(python -m deepksoc.design model_path={path}) first"
        )
    model = models.load_model(path)
    blob = models.load_gain(gain, model_path=path)
    K = blob["K"]
    checks.finite(f"{gain}: K", K)
    policy = SOCLQR(model, K)
    policy.design = blob.get("design", {})
    policy.report = blob.get("report", {})
    return policy
