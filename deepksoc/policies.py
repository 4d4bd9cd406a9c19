"""Feedback policies u = policy(x_{k|k-1}, Σ_{k|k-1}), batched: mean (B, n), cov (B, n, n) -> (B, m).

Every one is a :class:`~deepksoc.simulate.policy.Policy` (re-exported here): called on a batch
belief, ``reset()`` between runs, a record of what made it, the cost its design minimised.

* :class:`CELQR` — certainty equivalence: u = −K x_{k|k-1}, K the plant's LQR gain (with
  whichever filter the loop runs).
* :class:`SOCLQR` — the paper's dual controller (Fig. 2): u = −K_Ψ Ψ(η'_k) with
  η'_k = M(x_{k|k-1}, Σ_{k|k-1}) from the real filter, the one its model's data were made with.
* :class:`FullInformationLQR` — LQR on the true state: the floor no output-feedback
  policy can beat (the closed loop hands it the true state).
* :class:`ZeroInput` — u = 0, a yardstick.
* :mod:`deepksoc.scheduled` — the read-outs that schedule on the belief (SDRE, iLQR, finite
  horizon: a lifted model's gain file says which) and ``ce_sdre``, CE re-linearised per step.
* :class:`deepksoc.mpc.BeliefMPC` — belief-space MPC, the expert baseline, and
  :class:`deepksoc.search.SearchedPolicy`, the policy-search ceiling.

The built-in policies are built from ``conf/policy/<name>.yaml`` by ``_target_``, each given
the plant, the loop's filter and the cost (:func:`build`); :func:`evaluation_policies` builds
an evaluation's whole set. :func:`load` turns a saved lifted model and its gain into its
read-out's policy in one call (SOC-LQR for ``design.readout=lqr``), and a policy-search
checkpoint into its searched policy.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import Tensor

from deepksoc import checks, config, design, models, scheduled, search, systems
from deepksoc.costs import Cost, Objective
from deepksoc.errors import ConfigError, ModelFileError, ShapeError
from deepksoc.filters import BeliefFilter
from deepksoc.options import ReadoutKind
from deepksoc.simulate.policy import (
    AffineGain,
    FunctionPolicy,
    Policy,
    PolicyRecord,
    StepCounted,
    as_policy,
)

__all__ = ["Policy", "PolicyRecord", "FunctionPolicy", "as_policy", "CELQR", "SOCLQR",
           "FullInformationLQR", "ZeroInput", "soc_lqr", "load", "readout_policy", "build",
           "evaluation_policies"]


def _shown(K: Tensor) -> str:
    """A small gain in full, a large one by its shape."""
    return str([[round(float(v), 4) for v in row] for row in K]) if K.numel() <= 6 else \
        f"{K.shape[0]}x{K.shape[1]}"


class CELQR(Policy):
    """u = −K x_{k|k-1} (K: (m, n)), the LQR gain for the cost's Q, R (its design ignores Σ:
    its objective is the cost with w = 0)."""

    name = "ce_lqr"

    def __init__(self, K: Tensor, cost: Cost):
        self.K = torch.as_tensor(K, dtype=torch.float64)
        self.objective = Objective(cost.replace(uncertainty_weight=0.0))

    @classmethod
    def from_plant(cls, *, system, filter: BeliefFilter, cost: Cost) -> CELQR:
        """``conf/policy/ce_lqr.yaml``: the plant's certainty-equivalence gain."""
        return cls(design.ce_gain(system, cost).K, cost)

    def details(self) -> dict:
        return {"K": _shown(self.K)}

    def affine_gain(self) -> AffineGain:
        return AffineGain.of(eta=self.K, n=self.K.shape[1])  # x_{k|k-1}: η's first n entries

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        return -(mean @ self.K.T)


class FullInformationLQR(Policy):
    """u = −K x_k on the true state; ``closed_loop`` passes it ``true_state``."""

    name = "full_information"
    needs_true_state = True

    def __init__(self, K: Tensor, cost: Cost):
        self.K = torch.as_tensor(K, dtype=torch.float64)
        self.objective = Objective(cost, on_true_state=True)

    @classmethod
    def from_plant(cls, *, system, filter: BeliefFilter, cost: Cost) -> FullInformationLQR:
        """``conf/policy/full_information.yaml``: the plant's LQR gain on the true state."""
        return cls(design.ce_gain(system, cost).K, cost)

    def details(self) -> dict:
        return {"K": _shown(self.K)}

    def affine_gain(self) -> AffineGain:
        return AffineGain.of(state=self.K, n=self.K.shape[1])

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        if true_state is None:
            raise ShapeError("FullInformationLQR needs the true state (run it through closed_loop)")
        return -(true_state @ self.K.T)


class FiniteHorizonLQR(StepCounted):
    """Certainty equivalence over a finite horizon T: u_k = −K_k x̂_k with the time-varying LQR
    gains of the plant's (A, B) (exact for a linear f, else at the prior mean, as
    :func:`deepksoc.design.ce_gain`), the cost's Q and R and its terminal weight Q_N
    (``cost.terminal_Q``); ``on_true_state``: the same gains on x_k (the full-information floor
    of a finite-horizon problem). k counts from :meth:`reset`; a run longer than T is refused."""

    def __init__(self, system, cost: Cost, *, horizon: int, on_true_state: bool):
        self.name = "full_information" if on_true_state else "ce_lqr"
        self.needs_true_state = on_true_state
        T = checks.positive_int(f"policy.{self.name}.horizon", horizon)
        n, m = system.state_dim, system.input_dim
        x0, u0 = system.initial_mean[None], torch.zeros(1, m, dtype=system.dtype)
        A, B = system.jac_f(x0, u0)[0].double(), system.jac_f_u(x0, u0)[0].double()
        Q, R, P = cost.state_weight(n), cost.input_weight(m), cost.terminal_weight(n)
        gains = []
        for _ in range(T):
            K = torch.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
            P = Q + A.T @ P @ (A - B @ K)
            P = 0.5 * (P + P.T)
            gains.append(K)
        self.schedule = torch.stack(gains[::-1])  # (T, m, n)
        self.objective = Objective(cost.replace(uncertainty_weight=0.0), on_true_state)
        self.reset()

    @classmethod
    def from_plant(cls, *, system, filter: BeliefFilter, cost: Cost, horizon: int,
                   on_true_state: bool) -> FiniteHorizonLQR:
        """``conf/policy/ce_lqr_finite_horizon.yaml``, ``full_information_finite_horizon.yaml``."""
        return cls(system, cost, horizon=horizon, on_true_state=on_true_state)

    def details(self) -> dict:
        return {"horizon": self.schedule.shape[0]}

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        x = true_state if self.needs_true_state else mean
        if x is None:
            raise ShapeError(f"policy {self.name} needs the true state (run it through "
                             f"closed_loop)")
        K = self.schedule[self._take_step(self.schedule.shape[0], f"policy.{self.name}.horizon")]
        return -(x.to(K.dtype) @ K.T)


class ZeroInput(Policy):
    """u = 0 (no design: no objective)."""

    name = "zero"

    def __init__(self, input_dim: int):
        self.input_dim = checks.positive_int("input_dim", input_dim)

    @classmethod
    def from_plant(cls, *, system, filter: BeliefFilter, cost: Cost) -> ZeroInput:
        """``conf/policy/zero.yaml``."""
        return cls(system.input_dim)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        return mean.new_zeros(mean.shape[0], self.input_dim)


class SOCLQR(scheduled.LiftedPolicy):
    """u = −K_Ψ Ψ(M(x_{k|k-1}, Σ_{k|k-1})) for a lifted model and its gain K_Ψ (m, N).

    ``cost``: the cost the gain was designed for (the policy's objective; None when unknown);
    ``discount``: the design's γ (``design.discount``), kept for :meth:`redesigned`. The record's
    filter is the model's data's, the one the policy is made to run with; the evaluator refuses
    another one unless told otherwise.
    """

    name = "soc_lqr"

    def __init__(self, model, K: Tensor, cost: Cost | None = None, *,
                 discount: float | None = None, source: str | None = None):
        self.K = torch.as_tensor(K, dtype=torch.float64)
        if self.K.shape != (model.input_dim, model.lifted_dim):
            raise ShapeError(
                f"gain K has shape {tuple(self.K.shape)}, the model needs "
                f"({model.input_dim}, {model.lifted_dim})"
            )
        self._bind(model, cost, source)
        self.discount = discount

    def details(self) -> dict:
        return {"model": self.model.kind, "lifted_dim": self.model.lifted_dim,
                "w": None if self.cost is None else self.cost.uncertainty_weight,
                "discount": self.discount}

    def affine_gain(self) -> AffineGain | None:
        """Ψ = [η; 1] (a DMD model without observables, the paper's): affine, fused; any other
        dictionary (observables, a deep encoder) is stepped in Python."""
        m = self.model
        if not isinstance(m, models.DMDModel) or m.observables or not m.constant:
            return None
        d = m.eta_dim
        return AffineGain.of(eta=self.K[:, :d], constant=self.K[:, d], n=m.state_dim)

    def redesigned(self, cost: Cost) -> SOCLQR:
        """The policy of the same model with its gain designed anew for ``cost``."""
        return soc_lqr(self.model, cost, discount=self.discount, source=self.record.source)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        return -(self.lifted(mean, cov) @ self.K.T)


def soc_lqr(model, cost: Cost, *, discount: float | None = None,
            source: str | None = None) -> SOCLQR:
    """The SOC-LQR policy of a lifted model, its gain designed for ``cost``."""
    result = design.lifted_gain(model, cost, discount=discount)
    policy = SOCLQR(model, result.K, cost, discount=discount, source=source)
    policy.report = result.report
    return policy


def load(path: str | os.PathLike, gain: str | os.PathLike | None = None, *, system=None,
         allow_system_mismatch: bool = False) -> Policy:
    """SOC-LQR policy from a model file (or checkpoint) and the gain written beside it; or the
    searched policy of a ``python -m deepksoc.search`` checkpoint.

    Args:
        path: the model file; a gain file (``*.gain.pt``), whose model is found beside it; or
            a policy-search checkpoint (no gain).
        gain: the gain file; ``<model stem>.gain.pt`` by default.
        system: if given, the policy must record this system (``SystemMismatchError`` naming
            the differing fields otherwise, a warning with ``allow_system_mismatch``).
    """
    path = Path(path)
    if search.is_search_checkpoint(path):
        if gain is not None:
            raise ModelFileError(f"{path}: a policy-search checkpoint has no gain; drop gain=")
        policy = search.load_policy(path)
    else:
        policy = _load_soc_lqr(path, gain)
    if system is not None:
        systems.check_recorded(policy.record.system, system, f"policy {path}",
                               allow=allow_system_mismatch, key="allow_system_mismatch")
    return policy


def _load_soc_lqr(path: Path, gain) -> Policy:
    if path.suffix == ".npz":
        raise ModelFileError(f"{path}: a dataset, not a model; fit a model to it with "
                             f"python -m deepksoc.fit data_path={path}, then design its gain "
                             f"with python -m deepksoc.design model_path=<the model file>")
    if path.name.endswith(".gain.pt") and gain is None:
        gain = path
        path = path.with_name(models.load_gain(gain)["model_file"])
        if not path.is_file():
            raise ModelFileError(
                f"{gain}: designed for the model {path.name}, which is not beside it (a gain "
                f"written with out= elsewhere); load it with its model: "
                f"policies.load(<model>, gain={gain}) (eval.models.NAME=<model> reads the gain "
                f"beside the model only)")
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
    cost = Cost.from_record(blob["cost"]) if blob.get("cost") else None
    policy = readout_policy(model, K, cost, blob.get("design", {}), schedule=blob.get("schedule"),
                            source=str(path), key=f"{gain}: design.readout")
    policy.report = blob.get("report", {})
    return policy


def readout_policy(model, K: Tensor, cost: Cost | None, settings: dict, *,
                   schedule: Tensor | None = None, source: str | None = None,
                   key: str = "design.readout") -> Policy:
    """The policy of a lifted model's read-out (``settings``: the design's record,
    :func:`deepksoc.design.readouts.record`): SOC-LQR with the gain K for ``lqr``, the
    scheduled policies of :mod:`deepksoc.scheduled` (K their frozen-point fallback) for the
    others, the time-varying gains ``schedule`` for ``finite_horizon``."""
    readout = checks.option(ReadoutKind, key, settings.get("readout", "lqr"))
    discount = settings.get("discount")
    if readout is ReadoutKind.lqr:
        return SOCLQR(model, K, cost, discount=discount, source=source)
    if readout is ReadoutKind.finite_horizon:
        return scheduled.FiniteHorizon(model, schedule, cost, source=source)
    if readout is ReadoutKind.sdre:
        return scheduled.SDRE(model, cost, K_frozen=K, discount=discount, source=source,
                              **settings["sdre"])
    return scheduled.ILQR(model, cost, K_frozen=K, discount=discount, source=source,
                          sdre=settings["sdre"], **settings["ilqr"])


def build(node, *, system, filter: BeliefFilter, cost: Cost, name: str = "policy") -> Policy:
    """The policy of a ``conf/policy/<name>.yaml`` node (``_target_``), for ``system``, the
    loop's ``filter`` and ``cost``; ConfigError naming ``policy.<name>`` if it builds no Policy."""
    # partial: Hydra would turn the filter and the cost (dataclasses) passed to it into configs
    make = config.instantiate(node, f"policy.{name}", _partial_=True, _convert_="all")
    try:
        policy = make(system=system, filter=filter, cost=cost)
    except TypeError as exc:  # a key added to the node that the class does not take
        raise ConfigError(f"policy.{name}: cannot build {node['_target_']}: {exc}") from exc
    if not isinstance(policy, Policy):
        raise ConfigError(f"policy.{name}: {node['_target_']} built a {type(policy).__name__}, "
                          f"not a deepksoc Policy")
    return policy


def evaluation_policies(nodes, names, model_paths: dict, *, system, filter: BeliefFilter,
                        cost: Cost, allow_system_mismatch: bool, redesign: bool) -> dict:
    """An evaluation's policies, in order: each name of ``names`` built from its node of
    ``nodes`` (the composed ``policy`` config: ``conf/policy/*.yaml``), then each lifted model or
    search checkpoint of ``model_paths`` ({name: path}) loaded with :func:`load`.

    Args:
        allow_system_mismatch: load files recorded for another system (with a warning).
        redesign: design every SOC-LQR policy's gain anew for ``cost`` (a sweep over
            ``cost.uncertainty_weight``), instead of its gain file's.
    """
    unknown = [p for p in names if p not in nodes]
    if unknown:
        raise ConfigError(f"eval.policies: unknown policy {unknown[0]!r}; configured: "
                          f"{', '.join(nodes)} (conf/policy/; add one with "
                          f"+policy@policy.NAME=NAME), lifted models go in eval.model / eval.models")
    out = {name: build(nodes[name], system=system, filter=filter, cost=cost, name=name)
           for name in names}
    for name, path in model_paths.items():
        if name in out:
            raise ConfigError(f"eval.models: name {name!r} is already a built-in policy")
        policy = load(path)
        if policy.state_dim != system.state_dim:
            raise ConfigError(
                f"eval.models.{name}: {path} was made for state dimension {policy.state_dim}, "
                f"system '{system.name}' has {system.state_dim}")
        systems.check_recorded(policy.record.system, system, f"eval.models.{name}: {path}",
                               allow=allow_system_mismatch)
        if redesign and isinstance(policy, SOCLQR):
            policy = policy.redesigned(cost)
        out[name] = policy
    return out
