"""Belief-feedback policies of the direct policy search: u = π(η), η = [x_{k|k-1}, vech(chol Σ)],
trained by :mod:`deepksoc.search` and read back from its checkpoints here (:func:`load_policy`).

* ``affine``: u = −(G η + g), G (m, d), g (m,): the class SOC-LQR's read-out belongs to when
  Ψ = [η, 1] (a DMD model's gain is such a G, g), so its best member is SOC-LQR's ceiling.
* ``mlp``: the affine term minus an MLP of the normalised features φ(η), its last layer zero at
  the start. The features are a configurable map (``search_policy.features``, by ``_target_``):
  :class:`EtaFeatures` (η itself) or :class:`RatioFeatures` (η and, for chosen coordinates,
  x̂ᵢ/σᵢ and log σᵢ: the dual law's β = b̂/√P on the unknown-gain integrators).

Both start at the certainty-equivalence LQR gain (G = [K_CE, 0], g = 0), so the search starts
from CE-LQR and every step of it is measured against that start; or, given a ``base`` policy
(``search.base``: a ``conf/policy`` option such as the problem's own CE law, −ŷ/b̂ on
Åström–Helmersson), at that policy: u = base(x̂, Σ) − (G η + g) [− MLP(φ)], G and g zero.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import Tensor, nn

from deepksoc import checks, config, filters, info_state, systems
from deepksoc.costs import Cost, Objective
from deepksoc.errors import ConfigError, ModelFileError
from deepksoc.models.deep import INIT_DTYPE
from deepksoc.models.io import safe_torch_load
from deepksoc.options import PolicyClass, Weighting
from deepksoc.policies.common import build
from deepksoc.simulate.policy import Policy, PolicyRecord

# what a policy-search checkpoint's hyper-parameters say it is (a deep model's say nothing)
KIND = "policy_search"


def policy_class(value) -> PolicyClass:
    return checks.option(PolicyClass, "search_policy.policy", value)


class EtaFeatures:
    """φ(η) = η: the MLP reads the belief as it is encoded."""

    def dim(self, n: int) -> int:
        return info_state.eta_dim(n)

    def __call__(self, eta: Tensor) -> Tensor:
        return eta


class RatioFeatures:
    """φ(η) = [η, x̂ᵢ/σᵢ, log σᵢ for i in ``coordinates``], σᵢ² = Σᵢᵢ: the estimate in units of
    its own uncertainty (β = b̂/√P, what the dual laws are functions of), which an MLP on η
    would have to learn as a ratio of two of its inputs. For coordinates the filter never knows
    exactly (σᵢ > 0: a parameter, not a measured output of current timing)."""

    def __init__(self, *, coordinates: list[int]):
        coords = list(coordinates)
        if not coords or not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0
                                 for i in coords) or len(set(coords)) != len(coords):
            raise ConfigError(f"search_policy.features.coordinates: give distinct state "
                              f"coordinates (integers >= 0), got {coordinates!r}")
        self.coordinates = coords

    def dim(self, n: int) -> int:
        if max(self.coordinates) >= n:
            raise ConfigError(f"search_policy.features.coordinates: {max(self.coordinates)} is "
                              f"no coordinate of a {n}-state plant (0..{n - 1})")
        return info_state.eta_dim(n) + 2 * len(self.coordinates)

    def __call__(self, eta: Tensor) -> Tensor:
        mean, cov = info_state.decode_unchecked(eta)
        idx = torch.as_tensor(self.coordinates)
        var = torch.diagonal(cov, dim1=-2, dim2=-1)[..., idx]
        std = var.sqrt()
        return torch.cat([eta, mean[..., idx] / std, std.log()], dim=-1)


def feature_map(node):
    """The feature map of a ``search_policy.features`` node (``_target_``; None: η)."""
    if node is None:
        return EtaFeatures()
    made = config.instantiate(node, "search_policy.features", _convert_="all")
    if not (callable(made) and hasattr(made, "dim")):
        raise ConfigError(f"search_policy.features: {node.get('_target_')} built a "
                          f"{type(made).__name__}, not a feature map (EtaFeatures, RatioFeatures)")
    return made


def base_policy(node, *, system, filter, cost: Cost) -> Policy:
    """The ``search.base`` policy of a composed ``conf/policy`` node, for the plant: a policy of
    the belief (not of the true state); one that counts its steps (a finite horizon's gains)
    counts the search's episode, restarted with it."""
    policy = build(node, system=system, filter=filter, cost=cost, name="search.base")
    if policy.needs_true_state:
        raise ConfigError(f"search.base: {node.get('_target_')} reads the true state; the "
                          f"search's base must be a policy of the belief (e.g. ce_lqr, "
                          f"ce_gain, cautious)")
    return policy


class BeliefPolicy(nn.Module):
    """u = −(G η + g) [− MLP((η − mean)/std)] for η (B, d) -> u (B, m).

    Args:
        state_dim, input_dim: n, m of the plant.
        policy: 'affine' or 'mlp'; width, depth: the MLP's hidden layers (ignored for affine).
        gain0: the starting gain on x (m, n), the CE-LQR gain (ignored with a ``base``).
        eta_mean, eta_std: the MLP's input normalisation (of φ(η)), from a run of the start
            policy.
        features: the MLP's feature map φ (:func:`feature_map`; default η).
        base: a policy of the belief added to the output (its parameters are not trained);
            with one, G starts at zero.
    """

    def __init__(self, state_dim: int, input_dim: int, *, policy: str, width: int, depth: int,
                 gain0, eta_mean=None, eta_std=None, features=None, base: Policy | None = None):
        super().__init__()
        n, m = state_dim, input_dim
        d = info_state.eta_dim(n)
        self.kind = policy_class(policy)
        self.features = features or EtaFeatures()
        self.base = base
        width_in = self.features.dim(n)
        gain0 = torch.as_tensor(gain0, dtype=torch.float64)
        if tuple(gain0.shape) != (m, n):
            raise ConfigError(f"policy search: the starting gain has shape {tuple(gain0.shape)}, "
                              f"the plant needs ({m}, {n})")
        G = torch.zeros(m, d, dtype=torch.float64)
        if base is None:
            G[:, :n] = gain0
        self.gain = nn.Parameter(G)
        self.bias = nn.Parameter(torch.zeros(m, dtype=torch.float64))
        self.net = None
        if self.kind is PolicyClass.mlp:
            if not (isinstance(width, int) and width >= 1 and isinstance(depth, int) and depth >= 1):
                raise ConfigError(f"search_policy=mlp needs width >= 1 and depth >= 1, got "
                                  f"width={width!r}, depth={depth!r}")
            layers, size = [], width_in
            for _ in range(depth):
                layers += [nn.Linear(size, width, dtype=torch.float64), nn.Tanh()]
                size = width
            last = nn.Linear(size, m, dtype=torch.float64)
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)
            self.net = nn.Sequential(*layers, last)
        # read in the deep model's INIT_DTYPE: the policy must not depend on the default dtype
        mean = (torch.zeros(width_in, dtype=torch.float64) if eta_mean is None
                else torch.as_tensor(eta_mean, dtype=INIT_DTYPE))
        std = (torch.ones(width_in, dtype=torch.float64) if eta_std is None
               else torch.as_tensor(eta_std, dtype=INIT_DTYPE))
        self.register_buffer("eta_mean", mean.to(torch.float64).reshape(width_in))
        self.register_buffer("eta_std", std.to(torch.float64).reshape(width_in).clamp_min(1e-8))

    def forward(self, eta: Tensor) -> Tensor:
        u = -(eta @ self.gain.T + self.bias)
        if self.base is not None:
            u = u + self.base(*info_state.decode_unchecked(eta)).to(u.dtype)
        if self.net is not None:
            u = u - self.net((self.features(eta) - self.eta_mean) / self.eta_std)
        return u


class SearchedPolicy(Policy):
    """A trained :class:`BeliefPolicy` as an evaluator policy: u = π(encode(x_{k|k-1}, Σ_{k|k-1})).

    ``record``: the filter it was trained with (the evaluator refuses another one unless told
    otherwise), the plant's record, the checkpoint; ``objective``: the realised cost on the true
    state under ``cost`` (what the search minimises).
    """

    name = "policy_search"

    def __init__(self, net: BeliefPolicy, *, cost: Cost, record: PolicyRecord | None = None):
        self.net = net.eval()
        self.record = record or PolicyRecord()
        self.state_dim = info_state.state_dim_of(net.gain.shape[1])
        self.objective = Objective(cost, on_true_state=True)

    def details(self) -> dict:
        return {"policy": self.net.kind, "features": type(self.net.features).__name__,
                "base": None if self.net.base is None else self.net.base.name,
                "parameters": sum(p.numel() for p in self.net.parameters())}

    def reset(self) -> None:
        if self.net.base is not None:
            self.net.base.reset()

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        with torch.no_grad():
            return self.net(info_state.encode(mean, cov).to(torch.float64))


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
    record = hp.get("filter")
    # checkpoints written before the cost was one record held its Q and R alone
    cost = (Cost.from_record(hp["cost"]) if "cost" in hp
            else Cost(Q=hp.get("Q"), R=hp.get("R"), uncertainty_weight=0.0,
                      weighting=Weighting.paper))
    filt = None if record is None else filters.from_record(record)
    base = None
    if hp.get("base") is not None:
        base = base_policy(hp["base"], system=systems.from_record(hp.get("system"), str(path)),
                           filter=filt, cost=cost)
    net = BeliefPolicy(hp["state_dim"], hp["input_dim"], policy=hp["policy"], width=hp["width"],
                       depth=hp["depth"], gain0=[[0.0] * hp["state_dim"]] * hp["input_dim"],
                       eta_mean=hp.get("eta_mean"), eta_std=hp.get("eta_std"),
                       features=feature_map(hp.get("features")), base=base)
    state = {k.removeprefix("policy."): v for k, v in blob["state_dict"].items()
             if k.startswith("policy.")}
    try:
        net.load_state_dict(state)
    except RuntimeError as exc:
        raise ModelFileError(f"{path}: parameters do not fit a {hp['policy']} policy: {exc}") from exc
    return SearchedPolicy(net, cost=cost, record=PolicyRecord(
        filter=filt, system=hp.get("system"), source=str(path)))
