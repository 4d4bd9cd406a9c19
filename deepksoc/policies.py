"""Feedback policies u = policy(x_{k|k-1}, Σ_{k|k-1}), batched: mean (B, n), cov (B, n, n) -> (B, m).

* :class:`CELQR` — certainty equivalence: u = −K x_{k|k-1}, K the plant's LQR gain (with
  whichever filter the loop runs).
* :class:`SOCLQR` — the paper's dual controller (Fig. 2): u = −K_Ψ Ψ(η'_k) with
  η'_k = M(x_{k|k-1}, Σ_{k|k-1}) from the real filter, the one its model's data were made with.
* :class:`FullInformationLQR` — LQR on the true state: the floor no output-feedback
  policy can beat (the closed loop hands it the true state).
* :class:`ZeroInput` — u = 0, a yardstick.
* :class:`~deepksoc.mpc.BeliefMPC` — belief-space MPC, the expert baseline: the wide-sense cost
  minimised online along the filter's CE dynamics (:mod:`deepksoc.mpc`; ``eval.policies=[mpc]``).

:func:`load` turns a saved lifted model and its gain into an SOC-LQR policy in one call, and a
policy-search checkpoint (:mod:`deepksoc.search`) into its searched policy.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import Tensor

from deepksoc import checks, info_state
from deepksoc.costs import Weighting, weighting_of
from deepksoc.errors import ModelFileError, ShapeError


class Objective(NamedTuple):
    """The cost a policy's design minimises (the evaluator's ``design_objective``):
    x̂ᵀQx̂ + w·tr(QΣ) + uᵀRu on the filter's (x̂, Σ) (``reference`` weighting: w·tr Σ + uᵀRu),
    or xᵀQx + uᵀRu on the true state (``on_true_state``). Q, R as in config (None: I)."""

    weighting: Weighting
    w: float
    Q: Any
    R: Any
    on_true_state: bool = False


class CELQR:
    """u = −K x_{k|k-1} (K: (m, n)), the LQR gain for weights Q, R (its design ignores Σ: w = 0)."""

    name = "ce_lqr"

    def __init__(self, K: Tensor, Q=None, R=None):
        self.K = torch.as_tensor(K, dtype=torch.float64)
        self.objective = Objective(Weighting.paper, 0.0, Q, R)

    def __call__(self, mean: Tensor, cov: Tensor) -> Tensor:
        return -(mean @ self.K.T)


class FullInformationLQR:
    """u = −K x_k on the true state; ``closed_loop`` passes it ``true_state``."""

    name = "full_information"
    needs_true_state = True

    def __init__(self, K: Tensor, Q=None, R=None):
        self.K = torch.as_tensor(K, dtype=torch.float64)
        self.objective = Objective(Weighting.paper, 0.0, Q, R, on_true_state=True)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        if true_state is None:
            raise ShapeError("FullInformationLQR needs the true state (run it through closed_loop)")
        return -(true_state @ self.K.T)


class ZeroInput:
    """u = 0 (no design: no objective)."""

    name = "zero"
    objective = None

    def __init__(self, input_dim: int):
        self.input_dim = int(input_dim)

    def __call__(self, mean: Tensor, cov: Tensor) -> Tensor:
        return mean.new_zeros(mean.shape[0], self.input_dim)


class SOCLQR:
    """u = −K_Ψ Ψ(M(x_{k|k-1}, Σ_{k|k-1})) for a lifted model and its gain K_Ψ (m, N).

    ``design``: the design config the gain came from (weighting, Q, R, uncertainty_weight);
    it gives the policy's :class:`Objective`, None when unknown. ``filter``: the filter of the
    model's data (its record; None for a model that records none), the one the policy is made to
    run with; the evaluator refuses another one unless told otherwise.
    """

    name = "soc_lqr"

    def __init__(self, model, K: Tensor, design: dict | None = None):
        from deepksoc.models.io import recorded_filter

        self.model = model
        self.filter = recorded_filter(model)
        self.K = torch.as_tensor(K, dtype=torch.float64)
        self.design = dict(design or {})
        self.objective = None
        if all(k in self.design for k in ("weighting", "uncertainty_weight", "Q", "R")):
            d = self.design
            self.objective = Objective(weighting_of(d["weighting"]), float(d["uncertainty_weight"]),
                                       d["Q"], d["R"])
        if self.K.shape != (model.input_dim, model.lifted_dim):
            raise ShapeError(
                f"gain K has shape {tuple(self.K.shape)}, the model needs "
                f"({model.input_dim}, {model.lifted_dim})"
            )

    @property
    def state_dim(self) -> int:
        return self.model.state_dim

    @property
    def recorded_system(self) -> dict | None:
        from deepksoc.models.io import recorded_system

        return recorded_system(self.model)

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


def soc_lqr(model, design: dict) -> SOCLQR:
    """The SOC-LQR policy of a lifted model, its gain designed under ``design`` (a
    ``conf/design`` node as a plain dict, e.g. a gain file's with another uncertainty_weight)."""
    from deepksoc.design import from_config

    return SOCLQR(model, from_config(model, design).K, design=design)


def load(path: str | os.PathLike, gain: str | os.PathLike | None = None, *, system=None,
         allow_system_mismatch: bool = False):
    """SOC-LQR policy from a model file (or checkpoint) and the gain written beside it; or the
    searched policy of a ``python -m deepksoc.search`` checkpoint.

    Args:
        path: the model file; a gain file (``*.gain.pt``), whose model is found beside it; or
            a policy-search checkpoint (no gain).
        gain: the gain file; ``<model stem>.gain.pt`` by default.
        system: if given, the model must record this system (``SystemMismatchError`` naming
            the differing fields otherwise, a warning with ``allow_system_mismatch``).
    """
    from deepksoc import models
    from deepksoc.systems import check_recorded

    path = Path(path)
    from deepksoc import search

    if search.is_search_checkpoint(path):
        if gain is not None:
            raise ModelFileError(f"{path}: a policy-search checkpoint has no gain; drop gain=")
        policy = search.load_policy(path)
        if system is not None:
            check_recorded(policy.recorded_system, system, f"policy {path}",
                           allow=allow_system_mismatch, key="allow_system_mismatch")
        return policy
    if path.suffix == ".npz":
        raise ModelFileError(f"{path}: a dataset, not a model; fit a model to it with "
                             f"python -m deepksoc.fit data_path={path}, then design its gain "
                             f"with python -m deepksoc.design model_path=<the model file>")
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
    if system is not None:
        check_recorded(models.recorded_system(model), system, f"model {path}",
                       allow=allow_system_mismatch, key="allow_system_mismatch")
    blob = models.load_gain(gain, model_path=path)
    K = blob["K"]
    checks.finite(f"{gain}: K", K)
    policy = SOCLQR(model, K, design=blob.get("design", {}))
    policy.report = blob.get("report", {})
    policy.source = str(path)
    return policy


from deepksoc.mpc import BeliefMPC  # noqa: E402, F401 (re-exported: every policy is in this module)
