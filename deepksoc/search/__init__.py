"""Direct policy search: the best belief-feedback controller of a class, the ceiling of every
comparison.

A policy u = π(η) (:mod:`deepksoc.search.policy`: affine in η, or affine plus an MLP) is
trained by backpropagation through the batched closed loop (:mod:`deepksoc.search.loop`: the
true plant, the chosen filter on sampled measurements) to minimise the realised cost, as a
LightningModule (:mod:`deepksoc.search.module`, imported where training happens: reading a
searched policy needs no Lightning). ``python -m deepksoc.search`` (Hydra,
:mod:`deepksoc.cli.search`) writes checkpoints that :func:`deepksoc.policies.load` turns into a
policy like any other.
"""

from __future__ import annotations

import os
from pathlib import Path

from deepksoc import filters
from deepksoc.costs import Cost
from deepksoc.errors import ModelFileError
from deepksoc.models.io import safe_torch_load
from deepksoc.options import PolicyClass, Weighting
from deepksoc.search.loop import validation_cost
from deepksoc.search.policy import KIND, BeliefPolicy, SearchedPolicy
from deepksoc.simulate.policy import PolicyRecord

__all__ = ["BeliefPolicy", "PolicyClass", "SearchedPolicy", "load_policy", "is_search_checkpoint",
           "validation_cost", "KIND"]


def _checkpoint(path: Path) -> dict:
    blob = safe_torch_load(path, "checkpoint")
    if not isinstance(blob, dict) or "state_dict" not in blob:
        raise ModelFileError(f"{path}: not a Lightning checkpoint (no state_dict)")
    return blob


def is_search_checkpoint(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a checkpoint of ``python -m deepksoc.search`` (not of a deep model)."""
    path = Path(path)
    if path.suffix != ".ckpt" or not path.is_file():
        return False
    return _checkpoint(path).get("hyper_parameters", {}).get("kind") == KIND


def load_policy(path: str | os.PathLike) -> SearchedPolicy:
    """The searched policy of a checkpoint (``weights_only``), ready for the evaluator."""
    path = Path(path)
    blob = _checkpoint(path)
    hp = blob.get("hyper_parameters", {})
    if hp.get("kind") != KIND:
        raise ModelFileError(f"{path}: not a policy-search checkpoint")
    net = BeliefPolicy(hp["state_dim"], hp["input_dim"], policy=hp["policy"], width=hp["width"],
                       depth=hp["depth"], gain0=[[0.0] * hp["state_dim"]] * hp["input_dim"],
                       eta_mean=hp.get("eta_mean"), eta_std=hp.get("eta_std"))
    state = {k.removeprefix("policy."): v for k, v in blob["state_dict"].items()
             if k.startswith("policy.")}
    try:
        net.load_state_dict(state)
    except RuntimeError as exc:
        raise ModelFileError(f"{path}: parameters do not fit a {hp['policy']} policy: {exc}") from exc
    record = hp.get("filter")
    # checkpoints written before the cost was one record held its Q and R alone
    cost = (Cost.from_record(hp["cost"]) if "cost" in hp
            else Cost(Q=hp.get("Q"), R=hp.get("R"), uncertainty_weight=0.0,
                      weighting=Weighting.paper))
    return SearchedPolicy(net, cost=cost, record=PolicyRecord(
        filter=None if record is None else filters.from_record(record), system=hp.get("system"),
        source=str(path)))
