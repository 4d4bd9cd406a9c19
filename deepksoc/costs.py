"""The cost: one typed object for the weights every step shares (``conf/cost/*.yaml``).

The wide-sense cost (eq. 4) xᵀQx + w·tr(QΣ) + uᵀRu is a quadratic form in η (§III-D):
ηᵀQ**η = xᵀQx + w·tr(QΣ) with Q** = :func:`deepksoc.info_state.cost_weight`. On a lifted
model Ψ = [η, ...] the design weights Ψ with 𝒬 = blkdiag(Q**, 0) (``weighting: paper``), or
with w·I on vech(L) only (``reference``: the authors' code, which minimises tr Σ + uᵀRu and
never penalises the state; docs/paper-notes.md).

A :class:`Cost` is validated once, when it is built; the design (its lifted weights), the
metrics (the realised cost's Q and R), the belief MPC (its stage cost), the policy search and
the tuning of w all take it, and a design at another w is ``cost.replace(uncertainty_weight=w)``.
An :class:`Objective` is what a policy's design minimised: a cost, on the filter's belief or on
the true state. :func:`build` makes a Cost from its config (a ``conf/cost/<name>.yaml`` name or
a composed ``cost`` node).
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import Any, NamedTuple

import torch
from torch import Tensor

from deepksoc import checks, config, info_state
from deepksoc.errors import ConfigError, ShapeError
from deepksoc.options import Weighting


def weight_matrix(name: str, value, size: int, definite: bool = False) -> Tensor:
    """A cost weight from config: None or 'identity' -> I, a scalar -> s·I, else a (size, size)
    matrix; checked symmetric and positive semi-definite (definite: positive definite), with
    ``name`` (the config key, e.g. ``cost.Q``) in the message."""
    if value is None or (isinstance(value, str) and value == "identity"):
        return torch.eye(size, dtype=torch.float64)
    _refuse_word(name, value)
    t = checks.as_tensor(name, value, torch.float64)
    if t.dim() == 0:
        t = t * torch.eye(size, dtype=torch.float64)
    if t.shape != (size, size):
        raise ShapeError(f"{name}: expected shape ({size}, {size}), got {tuple(t.shape)}")
    (checks.spd_matrix if definite else checks.psd_matrix)(name, t)
    return t


def _refuse_word(name: str, value) -> None:
    """A word other than ``identity`` where a weight goes: say what a weight may be."""
    if isinstance(value, str):
        close = difflib.get_close_matches(value, ["identity"], n=1, cutoff=0.6)
        hint = f"; did you mean {name}={close[0]}?" if close else ""
        raise ConfigError(f"{name}: {value!r} is not a weight: give identity (I), a number s "
                          f"(s·I) or a square matrix ([[1, 0], [0, 2]]){hint}")


def _checked_spec(name: str, value, definite: bool):
    """A weight as configured (None, 'identity', a number or a square matrix), checked for all
    that does not depend on the system's dimensions; returned as plain Python."""
    if value is None or (isinstance(value, str) and value == "identity"):
        return "identity"
    _refuse_word(name, value)
    t = checks.as_tensor(name, value, torch.float64)
    if t.dim() not in (0, 2) or (t.dim() == 2 and t.shape[0] != t.shape[1]):
        raise ShapeError(f"{name}: expected a number or a square matrix, got shape {tuple(t.shape)}")
    weight_matrix(name, t, t.shape[0] if t.dim() == 2 else 1, definite)
    return t.tolist()


def quadratic(v: Tensor, M: Tensor) -> Tensor:
    """vᵀMv over the last dimension: v (..., q), M (q, q) -> (...)."""
    return ((v @ M) * v).sum(-1)


def trace_product(M: Tensor, cov: Tensor) -> Tensor:
    """tr(M Σ) for symmetric M (q, q) and Σ (..., q, q) -> (...)."""
    return (M * cov).sum((-1, -2))


@dataclasses.dataclass(frozen=True)
class Cost:
    """xᵀQx + w·tr(QΣ) + uᵀRu on the belief (the ``paper`` weighting), or w·tr Σ + uᵀRu
    (``reference``); the realised cost xᵀQx + uᵀRu on the true state uses Q and R.

    Args (``conf/cost/paper.yaml`` is their home):
        Q, R: the state and input weights: 'identity' (or None), a number s (s·I), or a matrix;
            Q symmetric positive semi-definite, R positive definite.
        uncertainty_weight: w ≥ 0 on tr(QΣ) (1: the paper's wide-sense cost).
        weighting: :class:`~deepksoc.options.Weighting` (or its name).
        terminal_Q: the weight of the final state x_N (as Q is given), or None: Q. A finite
            horizon's problem (light-dark as Platt et al. pose it) weighs arriving home, and the
            finite-horizon read-out's terminal cost is then x̂ᵀQ_N x̂ + w·tr(Q_N Σ).
    Raises:
        ConfigError, ShapeError, CovarianceError naming ``cost.<key>``.
    """

    Q: Any
    R: Any
    uncertainty_weight: float
    weighting: Weighting
    terminal_Q: Any = None

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "weighting", checks.option(Weighting, "cost.weighting", self.weighting))
        set_(self, "uncertainty_weight",
             checks.finite_number("cost.uncertainty_weight", self.uncertainty_weight, minimum=0.0))
        set_(self, "Q", _checked_spec("cost.Q", self.Q, definite=False))
        set_(self, "R", _checked_spec("cost.R", self.R, definite=True))
        if self.terminal_Q is not None:
            set_(self, "terminal_Q", _checked_spec("cost.terminal_Q", self.terminal_Q,
                                                   definite=False))

    # -- building and recording ----------------------------------------------------------------
    def replace(self, **changes) -> Cost:
        """The same cost with ``changes`` (e.g. ``uncertainty_weight=2.0``), validated anew."""
        return dataclasses.replace(self, **changes)

    def record(self) -> dict[str, Any]:
        """Plain, JSON-able values (files record the cost a gain was designed for)."""
        out = {"Q": self.Q, "R": self.R, "uncertainty_weight": self.uncertainty_weight,
               "weighting": self.weighting.value}
        if self.terminal_Q is not None:  # only then: older records stay equal to current ones
            out["terminal_Q"] = self.terminal_Q
        return out

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> Cost:
        return cls(**{k: record[k] for k in ("Q", "R", "uncertainty_weight", "weighting")},
                   terminal_Q=record.get("terminal_Q"))

    # -- the weights on a system's dimensions --------------------------------------------------
    def state_weight(self, n: int) -> Tensor:
        """Q (n, n)."""
        return weight_matrix("cost.Q", self.Q, n)

    def terminal_weight(self, n: int) -> Tensor:
        """Q_N (n, n): ``terminal_Q``, or Q where there is none."""
        if self.terminal_Q is None:
            return self.state_weight(n)
        return weight_matrix("cost.terminal_Q", self.terminal_Q, n)

    def input_weight(self, m: int) -> Tensor:
        """R (m, m), positive definite."""
        return weight_matrix("cost.R", self.R, m, definite=True)

    def lifted(self, model) -> tuple[Tensor, Tensor]:
        """(𝒬 (N, N), R (m, m)) for a lifted model (module docstring): blkdiag(Q**, 0) for the
        paper weighting, w·I on vech(L) for the reference one."""
        n, N = model.state_dim, model.lifted_dim
        Qx, Rm = self.state_weight(n), self.input_weight(model.input_dim)
        d = info_state.eta_dim(n)
        w = self.uncertainty_weight
        if self.weighting is Weighting.paper:
            block = info_state.cost_weight(Qx, w)
        else:
            block = torch.block_diag(torch.zeros(n, n, dtype=torch.float64),
                                     w * torch.eye(d - n, dtype=torch.float64))
        Qpsi = torch.zeros(N, N, dtype=torch.float64)
        Qpsi[:d, :d] = block
        return Qpsi, Rm

    def realised(self, x: Tensor, u: Tensor) -> Tensor:
        """The realised cost of trajectories (eq. 3, averaged over the N steps with the terminal
        state): (1/N)[x_NᵀQ_N x_N + Σ_{k<N} x_kᵀQx_k + u_kᵀRu_k] for the true states x
        (B, N+1, n) and inputs u (B, N, m) -> (B,)."""
        N, n = u.shape[1], x.shape[-1]
        state = quadratic(x[:, :N], self.state_weight(n))
        control = quadratic(u, self.input_weight(u.shape[-1]))
        return (state.sum(1) + control.sum(1) + quadratic(x[:, N], self.terminal_weight(n))) / N

    def belief_state_cost(self, mean: Tensor, cov: Tensor, Q: Tensor | None = None) -> Tensor:
        """The state part of the stage cost on a belief: x̂ᵀQx̂ + w·tr(QΣ) (paper) or w·tr Σ
        (reference); mean (..., n), cov (..., n, n) -> (...). ``Q``: the bound weight, if at hand."""
        if Q is None:
            Q = self.state_weight(mean.shape[-1])
        w = self.uncertainty_weight
        if self.weighting is Weighting.reference:
            return w * torch.diagonal(cov, dim1=-2, dim2=-1).sum(-1)
        return quadratic(mean, Q) + w * trace_product(Q, cov)


class Objective(NamedTuple):
    """The cost a policy's design minimises (the evaluator's ``design_objective``): ``cost``
    on the filter's belief, or xᵀQx + uᵀRu on the true state (``on_true_state``)."""

    cost: Cost
    on_true_state: bool = False


def build(spec) -> Cost:
    """The :class:`Cost` of ``spec``: a name (``conf/cost/<name>.yaml``), a composed ``cost``
    node (``_target_``), or a Cost as it is."""
    if isinstance(spec, Cost):
        return spec
    node = config.load_option("cost", spec) if isinstance(spec, str) else spec
    cost = config.instantiate(node, "cost", _convert_="all")
    if not isinstance(cost, Cost):
        raise ConfigError(f"cost: _target_ must build a deepksoc.costs.Cost, got "
                          f"{type(cost).__name__}")
    return cost
