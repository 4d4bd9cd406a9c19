"""What the design step writes for each read-out of a lifted model (``design.readout``), and the
arithmetic of the designs; each read-out is a policy class named by ``_target_`` in its node of
``conf/design/default.yaml``, which calls these (:mod:`deepksoc.policies.lifted`).

* ``lqr``: today's stationary gain K_Ψ; for a bilinear model at its frozen point (the data's mean
  Ψ, :attr:`~deepksoc.models.LiftedModel.frozen_point`), B(Ψ̄) = B + Σ_j N_jΨ̄.
* ``sdre``, ``ilqr``: the gain of a Riccati equation solved online, at the belief of every step
  (:mod:`deepksoc.policies.scheduled`); the design writes the frozen-point gain beside their settings, the
  gain a trajectory falls back on where its frozen pair is not stabilisable
  (``design.sdre.fallback: frozen``).
* ``finite_horizon``: the time-varying gains K_0..K_{T−1} of the finite-horizon problem
  Σ_{k<T} γᵏ(ΨᵀQΨ + uᵀRu) + γᵀ Ψ_TᵀQ_fΨ_T with Q_f the lifted weight of x_TᵀQ_f x_T + w·tr(Q_fΣ_T)
  (``design.finite_horizon.terminal_Q``), by the Riccati recursion on all of Ψ (a finite horizon
  needs no stabilisability, and the constant is one more coordinate).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from deepksoc import checks
from deepksoc.costs import Cost
from deepksoc.design.lqr import LQRResult, lqr
from deepksoc.design.lqr import value_matrix as lqr_value
from deepksoc.errors import ConfigError, DesignError
from deepksoc.options import ReadoutKind


@dataclass
class Design:
    """What a gain file holds: K_Ψ (the stationary or frozen-point gain), its Riccati solution,
    the report, and the schedule of a finite-horizon read-out (T, m, N); with the last, its
    values (T + 1, N, N): Ψᵀ P_s Ψ the cost-to-go with s steps to go (not saved: made again
    from the model and the cost by :func:`finite_horizon`)."""

    K: Tensor
    P: Tensor
    report: dict[str, Any] = field(default_factory=dict)
    schedule: Tensor | None = None
    values: Tensor | None = None


def input_matrix_at(model, psi: Tensor | None = None) -> Tensor:
    """B of a linear model; B(Ψ) of a bilinear one at ``psi`` (its frozen point by default)."""
    with torch.no_grad():
        if not model.bilinear:
            return model.B.detach().double()
        point = model.frozen_point if psi is None else psi
        return model.input_matrix(point.detach().double()).detach().double()


def stationary(model, cost: Cost, *, discount: float | None) -> LQRResult:
    """The LQR gain of a lifted model under ``cost`` (a bilinear one frozen at its frozen point)."""
    Qpsi, Rm = cost.lifted(model)
    with torch.no_grad():
        A = model.A.detach().double()
    result = lqr(A, input_matrix_at(model), Qpsi, Rm, constant_index=model.constant_index,
                 discount=discount)
    result.report.update(weighting=cost.weighting.value,
                         uncertainty_weight=cost.uncertainty_weight)
    if model.bilinear:
        result.report["frozen_at"] = "the data's mean Ψ"
    return result


def value_matrix(model, cost: Cost, *, discount: float | None) -> Tensor:
    """M (N, N): Ψᵀ M Ψ is the cost-to-go the stationary design of ``model`` under ``cost``
    assigns (:func:`deepksoc.design.lqr.value_matrix`; a bilinear model frozen at its point)."""
    result = stationary(model, cost, discount=discount)
    Qpsi, Rm = cost.lifted(model)
    with torch.no_grad():
        A = model.A.detach().double()
    return lqr_value(A, input_matrix_at(model), Qpsi, Rm, result.P,
                     constant_index=model.constant_index, discount=discount)


def finite_horizon(model, cost: Cost, *, horizon: int, terminal_Q, discount: float | None,
                   ) -> Design:
    """K_0..K_{T−1} (T, m, N) of the finite-horizon problem (module docstring), P_0, and the
    values P_s of s = 0 … T steps to go (P_0 the terminal weight's, P_T the first step's)."""
    T = checks.positive_int("design.finite_horizon.horizon", horizon)
    Qpsi, Rm = cost.lifted(model)
    # the design's own terminal weight, else the cost's (its Q where it has none)
    own = cost.terminal_Q if cost.terminal_Q is not None else cost.Q
    terminal = cost.replace(Q=own if terminal_Q is None else terminal_Q, terminal_Q=None)
    try:
        Qf = terminal.lifted(model)[0]
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"design.finite_horizon.terminal_Q: {exc}") from exc
    g = 1.0 if discount is None else float(discount)
    with torch.no_grad():
        A = model.A.detach().double()
    B = input_matrix_at(model)
    P, gains, values = Qf, [], [Qf]
    for _ in range(T):
        S = Rm + g * B.T @ P @ B
        K = torch.linalg.solve(S, g * B.T @ P @ A)
        P = Qpsi + g * A.T @ P @ (A - B @ K)
        P = 0.5 * (P + P.T)
        gains.append(K)
        values.append(P)
    schedule = torch.stack(gains[::-1])
    if not bool(torch.isfinite(schedule).all()):
        raise DesignError(f"design.finite_horizon: the Riccati recursion over {T} steps left "
                          f"non-finite gains (the lifted model grows too fast for this horizon)")
    report = {"readout": ReadoutKind.finite_horizon.value, "horizon": T,
              "gain_max_abs": float(schedule.abs().max()), "riccati_max_abs": float(P.abs().max()),
              "weighting": cost.weighting.value, "uncertainty_weight": cost.uncertainty_weight}
    return Design(K=schedule[0], P=P, report=report, schedule=schedule,
                  values=torch.stack(values))


def record(options: dict) -> dict:
    """The settings a read-out's design depends on, as its gain file records them: the discount,
    the read-out's name and its own node (``_target_``, the class, included; ``ilqr`` with
    ``sdre``'s, its terminal cost)."""
    readout = checks.option(ReadoutKind, "design.readout", options.get("readout", "lqr"))
    out = {"discount": options.get("discount"), "readout": readout.value}
    for node in {ReadoutKind.lqr: ("lqr",), ReadoutKind.sdre: ("sdre",),
                 ReadoutKind.ilqr: ("sdre", "ilqr"),
                 ReadoutKind.finite_horizon: ("finite_horizon",)}[readout]:
        if not isinstance(options.get(node), dict):
            raise ConfigError(f"design.{node}: missing; the {readout.value} read-out reads it "
                              f"(conf/design/default.yaml)")
        out[node] = dict(options[node])
    return out
