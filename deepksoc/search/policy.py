"""Belief-feedback policies of the direct policy search: u = π(η), η = [x_{k|k-1}, vech(chol Σ)].

* ``affine``: u = −(G η + g), G (m, d), g (m,): the class SOC-LQR's read-out belongs to when
  Ψ = [η, 1] (a DMD model's gain is such a G, g), so its best member is SOC-LQR's ceiling.
* ``mlp``: the affine term minus an MLP of the normalised η, its last layer zero at the start.

Both start at the certainty-equivalence LQR gain (G = [K_CE, 0], g = 0), so the search starts
from CE-LQR and every step of it is measured against that start.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from deepksoc import checks, info_state
from deepksoc.costs import Cost, Objective
from deepksoc.errors import ConfigError
from deepksoc.models.deep import INIT_DTYPE
from deepksoc.options import PolicyClass
from deepksoc.simulate.policy import Policy, PolicyRecord

# what a policy-search checkpoint's hyper-parameters say it is (a deep model's say nothing)
KIND = "policy_search"


def policy_class(value) -> PolicyClass:
    return checks.option(PolicyClass, "search_policy.policy", value)


class BeliefPolicy(nn.Module):
    """u = −(G η + g) [− MLP((η − mean)/std)] for η (B, d) -> u (B, m).

    Args:
        state_dim, input_dim: n, m of the plant.
        policy: 'affine' or 'mlp'; width, depth: the MLP's hidden layers (ignored for affine).
        gain0: the starting gain on x (m, n), the CE-LQR gain.
        eta_mean, eta_std: the MLP's input normalisation (d,), from a run of the start policy.
    """

    def __init__(self, state_dim: int, input_dim: int, *, policy: str, width: int, depth: int,
                 gain0, eta_mean=None, eta_std=None):
        super().__init__()
        n, m = state_dim, input_dim
        d = info_state.eta_dim(n)
        self.kind = policy_class(policy)
        gain0 = torch.as_tensor(gain0, dtype=torch.float64)
        if tuple(gain0.shape) != (m, n):
            raise ConfigError(f"policy search: the starting gain has shape {tuple(gain0.shape)}, "
                              f"the plant needs ({m}, {n})")
        G = torch.zeros(m, d, dtype=torch.float64)
        G[:, :n] = gain0
        self.gain = nn.Parameter(G)
        self.bias = nn.Parameter(torch.zeros(m, dtype=torch.float64))
        self.net = None
        if self.kind is PolicyClass.mlp:
            if not (isinstance(width, int) and width >= 1 and isinstance(depth, int) and depth >= 1):
                raise ConfigError(f"search_policy=mlp needs width >= 1 and depth >= 1, got "
                                  f"width={width!r}, depth={depth!r}")
            layers, size = [], d
            for _ in range(depth):
                layers += [nn.Linear(size, width, dtype=torch.float64), nn.Tanh()]
                size = width
            last = nn.Linear(size, m, dtype=torch.float64)
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)
            self.net = nn.Sequential(*layers, last)
        # read in the deep model's INIT_DTYPE: the policy must not depend on the default dtype
        mean = (torch.zeros(d, dtype=torch.float64) if eta_mean is None
                else torch.as_tensor(eta_mean, dtype=INIT_DTYPE))
        std = (torch.ones(d, dtype=torch.float64) if eta_std is None
               else torch.as_tensor(eta_std, dtype=INIT_DTYPE))
        self.register_buffer("eta_mean", mean.to(torch.float64).reshape(d))
        self.register_buffer("eta_std", std.to(torch.float64).reshape(d).clamp_min(1e-8))

    def forward(self, eta: Tensor) -> Tensor:
        u = -(eta @ self.gain.T + self.bias)
        if self.net is not None:
            u = u - self.net((eta - self.eta_mean) / self.eta_std)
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
        self.state_dim = info_state.state_dim_of(net.eta_mean.shape[0])
        self.objective = Objective(cost, on_true_state=True)

    def details(self) -> dict:
        return {"policy": self.net.kind,
                "parameters": sum(p.numel() for p in self.net.parameters())}

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        with torch.no_grad():
            return self.net(info_state.encode(mean, cov).to(torch.float64))
