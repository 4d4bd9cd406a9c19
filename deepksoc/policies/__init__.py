"""Feedback policies u = policy(x_{k|k-1}, Σ_{k|k-1}), batched: mean (B, n), cov (B, n, n) -> (B, m).

Every one is a :class:`~deepksoc.simulate.policy.Policy` (re-exported here): called on a batch
belief, ``reset()`` between runs, a record of what made it, the cost its design minimised, the
report of its design. The controllers live here, one module per family:

* :mod:`.lqr` — the plant's own LQR: certainty equivalence (:class:`CELQR`), the
  full-information floor (:class:`FullInformationLQR`), their finite-horizon forms, u = 0;
* :mod:`.lifted` — the read-outs of a lifted model (:class:`SOCLQR`, the paper's dual
  controller; the finite-horizon gains), each designed and built by its class;
* :mod:`.scheduled` — Riccati equations solved at every step's belief: the lifted SDRE and iLQR
  read-outs, certainty equivalence re-linearised (``ce_sdre``) and its full-information form;
* :mod:`.mpc` — belief-space MPC, the expert baseline;
* :mod:`.dual_laws` — the literature's unknown-gain laws (CE, cautious, Åström–Helmersson's);
* :mod:`.belief_dp` — the optimal ceiling by dynamic programming over a 2-D Gaussian belief;
* :mod:`.searched` — the policy search's belief policies (trained by :mod:`deepksoc.search`).

The built-in policies are built from ``conf/policy/<name>.yaml`` by ``_target_``, each given
the plant, the loop's filter and the cost (:func:`build`); :func:`evaluation_policies` builds
an evaluation's whole set. :func:`load` turns a saved lifted model and its gain into its
read-out's policy in one call (:mod:`.readouts`: the class ``_target_`` names), and a
policy-search checkpoint into its searched policy.
"""

from __future__ import annotations

import os
from pathlib import Path

from deepksoc import checks, models, systems
from deepksoc.costs import Cost
from deepksoc.design.readouts import Design
from deepksoc.errors import ConfigError, ModelFileError
from deepksoc.filters import BeliefFilter
from deepksoc.policies import adp, readouts, searched
from deepksoc.policies.common import StepCounted, build
from deepksoc.policies.lifted import SOCLQR, FiniteHorizon, LiftedPolicy, soc_lqr
from deepksoc.policies.lqr import CELQR, FiniteHorizonLQR, FullInformationLQR, ZeroInput
from deepksoc.simulate.policy import FunctionPolicy, Policy, PolicyRecord, as_policy

__all__ = ["Policy", "PolicyRecord", "FunctionPolicy", "as_policy", "StepCounted", "CELQR",
           "FullInformationLQR", "FiniteHorizonLQR", "ZeroInput", "LiftedPolicy", "SOCLQR",
           "FiniteHorizon", "soc_lqr", "load", "build", "evaluation_policies", "readouts"]


def load(path: str | os.PathLike, gain: str | os.PathLike | None = None, *, system=None,
         allow_system_mismatch: bool = False) -> Policy:
    """SOC-LQR policy from a model file (or checkpoint) and the gain written beside it; the
    searched policy of a ``python -m deepksoc.search`` checkpoint; or the ``adp`` policy of a
    fitted value file (:func:`deepksoc.policies.adp.save`).

    Args:
        path: the model file; a gain file (``*.gain.pt``), whose model is found beside it; a
            policy-search checkpoint or a fitted value file (no gain).
        gain: the gain file; ``<model stem>.gain.pt`` by default.
        system: if given, the policy must record this system (``SystemMismatchError`` naming
            the differing fields otherwise, a warning with ``allow_system_mismatch``).
    """
    path = Path(path)
    if adp.is_fitted_value(path):
        if gain is not None:
            raise ModelFileError(f"{path}: a fitted value file has no gain; drop gain=")
        policy = adp.load(path, system=system)
    elif searched.is_search_checkpoint(path):
        if gain is not None:
            raise ModelFileError(f"{path}: a policy-search checkpoint has no gain; drop gain=")
        policy = searched.load_policy(path)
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
    checks.finite(f"{gain}: K", blob["K"])
    cost = Cost.from_record(blob["cost"]) if blob.get("cost") else None
    made = Design(K=blob["K"], P=blob.get("P"), report=blob.get("report", {}),
                  schedule=blob.get("schedule"))
    return readouts.policy(model, made, cost, blob.get("design", {}), source=str(path),
                           key=f"{gain}: design.readout")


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
