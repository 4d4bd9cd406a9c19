"""Policies that schedule on the belief: a Riccati equation solved at every step, batched.

Where the input moves the uncertainty (the unknown-gain integrator), one fixed gain is wrong on
the trajectories whose belief sits far from where it was designed; these re-solve at the belief
each step instead, all trajectories of a batch at once (:mod:`deepksoc.design.batched`).

* :class:`SDRE` (``design.readout=sdre``): freeze B(Ψ_k) = B + Σ_j N_jΨ_k of a lifted model and
  solve the discrete Riccati equation for (A, B(Ψ_k)); u = −K(Ψ_k)Ψ_k.
* :class:`ILQR` (``ilqr``): receding-horizon iterative LQR over H steps on the lifted model, the
  bilinear model linearised along its own predicted trajectory, warm-started from the previous
  plan shifted, with the SDRE solution at Ψ_k as terminal cost.
* :class:`CESDRE` (``conf/policy/ce_sdre.yaml``): certainty equivalence re-linearised at the
  current estimate, the plant's Jacobians at (x̂_k, u = 0) and their Riccati equation; on the
  unknown gain, certainty-equivalence adaptive control, u = −k(b̂)x̂.

A trajectory whose frozen pair has no stabilising solution (the solve did not converge, or its
closed loop is not stable) falls back as ``fallback`` says (:class:`~deepksoc.options.Fallback`);
:meth:`Policy.fallbacks` counts, per trajectory, the steps at which it did.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor

from deepksoc import checks
from deepksoc.costs import Cost, Objective, quadratic
from deepksoc.design import batched, lqr
from deepksoc.design.lqr import HELD_ATOL
from deepksoc.design.readouts import Design
from deepksoc.errors import DesignError, ShapeError, UnstabilisableError
from deepksoc.options import Fallback
from deepksoc.policies.lifted import LiftedPolicy
from deepksoc.simulate.policy import Policy


class _Scheduled(Policy):
    """What the scheduled policies share: the fallback and its count per trajectory."""

    fallback_key = "design.sdre.fallback"

    def reset(self) -> None:
        self._count: Tensor | None = None
        self._previous: Tensor | None = None

    def fallbacks(self) -> Tensor | None:
        return self._count

    def _trusted(self, g: batched.Gains, frozen: Tensor | None, what: str) -> Tensor:
        """Each trajectory's gain (b, m, N): its own where ``g.ok``, else the fallback's."""
        b = g.K.shape[0]
        if getattr(self, "_count", None) is None or self._count.shape[0] != b:
            self._count = torch.zeros(b, dtype=torch.long)
            self._previous = None
        bad = ~g.ok
        if not bool(bad.any()):
            self._previous = g.K
            return g.K
        self._count += bad.long()
        previous = self._previous if self.fallback is Fallback.previous else None
        if self.fallback is Fallback.error or (previous is None and frozen is None):
            i = int(bad.nonzero()[0])
            why = "" if self.fallback is Fallback.error else " and no earlier gain to fall back on"
            r = float(g.radius[i])
            how = (f"closed-loop spectral radius {r:.4g}" if r == r
                   else "no coordinate the input moves, or no convergence")
            raise UnstabilisableError(
                f"{what}: trajectory {i} has no stabilising Riccati solution at its belief "
                f"({how}){why}; set "
                f"{self.fallback_key}=frozen or previous to run on", eigenvalue=None)
        K = g.K.clone()
        K[bad] = (previous[bad] if previous is not None else frozen.to(K.dtype))
        self._previous = K
        return K


def lifted_split(model) -> list[int]:
    """The constant coordinate and the held ones of a lifted model: rows of [A, B, N] equal to
    [e_i, 0, 0], whatever the input (b̂ of the unknown gain in CE mode)."""
    c = model.constant_index
    with torch.no_grad():
        held = batched.held(model.A.detach()[None].double(), model.B.detach()[None].double(),
                            HELD_ATOL)
    if model.bilinear:
        moved = model.N.detach().abs().amax(0).amax(-1) > HELD_ATOL  # (N,) rows N moves
        held = [i for i in held if not bool(moved[i])]
    return ([] if c is None else [c]) + [i for i in held if i != c]


class SDRE(_Scheduled, LiftedPolicy):
    """u = −K(Ψ_k)Ψ_k, K(Ψ) the Riccati gain of (A, B(Ψ)) under the lifted cost (module docstring).

    Args:
        model: a lifted model (linear: K is the LQR gain at every step; bilinear: scheduled).
        cost: the cost it minimises; discount: γ (None: the affine formulation).
        K_frozen: the frozen-point gain (the design's), the ``frozen`` fallback.
        fallback, iterations, rtol: ``design.sdre`` (conf/design/default.yaml, their home: no
            defaults here).
    """

    name = "soc_sdre"

    def __init__(self, model, cost: Cost, *, K_frozen: Tensor, discount: float | None,
                 fallback, iterations: int, rtol: float, source: str | None = None,
                 report: Mapping | None = None):
        self._bind(model, cost, source, report)
        self.discount = discount
        self.fallback = checks.option(Fallback, "design.sdre.fallback", fallback)
        self.iterations = checks.positive_int("design.sdre.iterations", iterations)
        self.rtol = checks.finite_number("design.sdre.rtol", rtol, minimum=0.0)
        self.K_frozen = torch.as_tensor(K_frozen, dtype=torch.float64)
        if self.K_frozen.shape != (model.input_dim, model.lifted_dim):
            raise ShapeError(f"K_frozen has shape {tuple(self.K_frozen.shape)}, the model needs "
                             f"({model.input_dim}, {model.lifted_dim})")
        self.Q, self.R = cost.lifted(model)
        self.split = lifted_split(model)
        self.reset()

    @classmethod
    def from_design(cls, model, design: Design, cost: Cost, settings: Mapping, *,
                    source: str | None = None) -> SDRE:
        """``settings["sdre"]`` (``design.sdre``) and the design's frozen-point gain."""
        return cls(model, cost, K_frozen=design.K, discount=settings.get("discount"),
                   source=source, report=design.report, **_node(settings, "sdre"))

    def details(self) -> dict:
        return {"model": self.model.kind, "lifted_dim": self.model.lifted_dim,
                "w": self.cost.uncertainty_weight, "discount": self.discount,
                "fallback": self.fallback.value}

    def gains_at(self, psi: Tensor, warm: Tensor | None = None) -> batched.Gains:
        """The Riccati solutions of the pairs frozen at each row of psi (b, N); ``warm``: the
        previous step's, where the solve starts (Newton–Kleinman)."""
        with torch.no_grad():
            Bpsi = self.model.input_matrix(psi).double()
            A = self.model.A.detach().double()
        return batched.stationary_gains(A, Bpsi, self.Q, self.R, split=self.split,
                                        discount=self.discount, iterations=self.iterations,
                                        rtol=self.rtol, warm=warm)

    def reset(self) -> None:
        super().reset()
        self._warm: Tensor | None = None

    def _solved(self, psi: Tensor) -> batched.Gains:
        """This step's solutions, warm-started from the last step's where they were trusted."""
        g = self.gains_at(psi, getattr(self, "_warm", None))
        self._warm = g.P  # (a failed trajectory's start fails Newton–Kleinman: solved afresh)
        return g

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        psi = self.lifted(mean, cov)
        K = self._trusted(self._solved(psi), self.K_frozen, f"policy {self.name}")
        return -(K @ psi[..., None])[..., 0]


class ILQR(SDRE):
    """Receding-horizon iterative LQR on the lifted model (module docstring).

    Each step: the plan (b, H, m), the previous one shifted (at the first step, the frozen-point
    gain rolled out), rolled through the model; the model linearised along it, A_t = A + Σ_j
    ū_{t,j}N_j, B_t = B(Ψ̄_t), the affine drift c_t = −Σ_j ū_{t,j}N_jΨ̄_t; the time-varying LQ
    problem solved backwards from the terminal V(Ψ_H) = the SDRE relative value at Ψ_k; the new
    plan rolled forward through the bilinear model with its feedback, its feed-forward scaled
    by the α of the lowest planned cost among 1, ½, ¼ and 0 (0: the previous plan, so the cost
    never rises). ``iterations`` passes; u_k the plan's first input.
    """

    name = "soc_ilqr"
    STEPS = (1.0, 0.5, 0.25, 0.0)

    def __init__(self, model, cost: Cost, *, K_frozen: Tensor, discount: float | None,
                 horizon: int, iterations: int, sdre: dict,
                 source: str | None = None, report: Mapping | None = None):
        super().__init__(model, cost, K_frozen=K_frozen, discount=discount,
                         source=source, report=report, **sdre)
        self.horizon = checks.positive_int("design.ilqr.horizon", horizon)
        self.passes = checks.positive_int("design.ilqr.iterations", iterations)
        self.gamma = 1.0 if discount is None else float(discount)
        frozen = model.frozen_point if model.bilinear else None
        point = (torch.zeros(model.lifted_dim, dtype=torch.float64) if frozen is None
                 else frozen.detach().double())
        if model.constant_index is not None:
            point = point.clone()
            point[model.constant_index] = 1.0
        g = self.gains_at(point[None])
        if not bool(g.ok.all()):
            raise DesignError("design.readout=ilqr: the frozen point has no stabilising Riccati "
                              "solution for the terminal cost")
        self.V_frozen = batched.relative_value(g, model.lifted_dim)[0]

    @classmethod
    def from_design(cls, model, design: Design, cost: Cost, settings: Mapping, *,
                    source: str | None = None) -> ILQR:
        """``settings["ilqr"]`` (``design.ilqr``), its terminal cost's ``settings["sdre"]``."""
        return cls(model, cost, K_frozen=design.K, discount=settings.get("discount"),
                   source=source, report=design.report, sdre=_node(settings, "sdre"),
                   **_node(settings, "ilqr"))

    def details(self) -> dict:
        return {**super().details(), "horizon": self.horizon, "iterations": self.passes}

    def reset(self) -> None:
        super().reset()
        self._plan: Tensor | None = None

    def _rollout(self, psi0: Tensor, plan: Tensor) -> Tensor:
        out, psi = [psi0], psi0
        for t in range(plan.shape[1]):
            psi = self.model.step(psi, plan[:, t])
            out.append(psi)
        return torch.stack(out, 1)  # (b, H+1, N)

    def _cost(self, traj: Tensor, plan: Tensor, V: Tensor) -> Tensor:
        w = self.gamma ** torch.arange(self.horizon + 1, dtype=traj.dtype)
        stage = quadratic(traj[:, :-1], self.Q) + quadratic(plan, self.R)
        final = (traj[:, -1, None, :] @ V @ traj[:, -1, :, None])[:, 0, 0]
        return (w[:-1] * stage).sum(1) + w[-1] * final

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        psi0 = self.lifted(mean, cov)
        N = psi0.shape[1]
        with torch.no_grad():
            g = self._solved(psi0)
            self._trusted(g, self.K_frozen, f"policy {self.name}")  # counted, or refused
            V = torch.where(g.ok[:, None, None], batched.relative_value(g, N), self.V_frozen)
            plan = self._initial_plan(psi0)
            for _ in range(self.passes):
                plan = self._improved(psi0, plan, V)
            self._plan = plan
        return plan[:, 0].clone()

    def _initial_plan(self, psi0: Tensor) -> Tensor:
        b = psi0.shape[0]
        if self._plan is not None and self._plan.shape[0] == b:
            return torch.cat([self._plan[:, 1:], self._plan[:, -1:]], 1)
        inputs, psi = [], psi0
        for _ in range(self.horizon):
            u = -(psi @ self.K_frozen.T)
            inputs.append(u)
            psi = self.model.step(psi, u)
        return torch.stack(inputs, 1)

    def _improved(self, psi0: Tensor, plan: Tensor, V: Tensor) -> Tensor:
        model, H, g = self.model, self.horizon, self.gamma
        traj = self._rollout(psi0, plan)
        A0 = model.A.detach().double()
        Ns = model.N.detach().double() if model.bilinear else None
        P, p = V, torch.zeros_like(psi0)
        Ks, ks = [None] * H, [None] * H
        for t in reversed(range(H)):
            Bt = model.input_matrix(traj[:, t]).double()
            if Ns is None:
                At, ct = A0.expand_as(P), torch.zeros_like(psi0)
            else:
                At = A0 + torch.einsum("bj,jac->bac", plan[:, t], Ns)
                ct = -torch.einsum("bj,jac,bc->ba", plan[:, t], Ns, traj[:, t])
            gP, gp = g * P, g * p
            BtP = Bt.mT @ gP
            S = self.R + BtP @ Bt
            K = torch.linalg.solve(S, BtP @ At)
            pull = _mv(gP, ct) + gp  # the gradient V' meets through the drift
            k = _mv(torch.linalg.solve(S, Bt.mT), pull)
            closed = At - Bt @ K
            P = self.Q + At.mT @ gP @ closed
            P = 0.5 * (P + P.mT)
            p = _mv(closed.mT, pull)
            Ks[t], ks[t] = K, k
        best, best_cost = plan, self._cost(traj, plan, V)
        for alpha in self.STEPS[:-1]:
            psi, inputs = psi0, []
            for t in range(H):
                target = -_mv(Ks[t], traj[:, t]) - ks[t]  # the LQ input at the nominal
                u = plan[:, t] + alpha * (target - plan[:, t]) - _mv(Ks[t], psi - traj[:, t])
                inputs.append(u)
                psi = model.step(psi, u)
            candidate = torch.stack(inputs, 1)
            cost = self._cost(self._rollout(psi0, candidate), candidate, V)
            better = torch.isfinite(cost) & (cost < best_cost)
            best = torch.where(better[:, None, None], candidate, best)
            best_cost = torch.where(better, cost, best_cost)
        return best


class CESDRE(_Scheduled):
    """Certainty equivalence re-linearised at the current estimate (module docstring): at every
    step, A = ∂f/∂x and B = ∂f/∂u at (x̂_k, 0), their LQR gain under the cost's Q and R (the held
    coordinates, rows [e_i, 0] on every trajectory, split off as the design does), u = −K(x̂)x̂.
    ``fallback`` as :class:`SDRE`'s, ``frozen`` being the CE-LQR gain at the prior mean (which
    must then exist: ``previous`` or ``error`` where the prior has no input authority)."""

    name = "ce_sdre"
    fallback_key = "policy.ce_sdre.fallback"

    def __init__(self, system, cost: Cost, *, fallback, discount: float | None, iterations: int,
                 rtol: float):
        self.system, self.cost, self.discount = system, cost, discount
        key = f"policy.{self.name}"
        self.fallback = checks.option(Fallback, f"{key}.fallback", fallback)
        self.iterations = checks.positive_int(f"{key}.iterations", iterations)
        self.rtol = checks.finite_number(f"{key}.rtol", rtol, minimum=0.0)
        self.Q, self.R = cost.state_weight(system.state_dim), cost.input_weight(system.input_dim)
        self.K_frozen = None
        if self.fallback is Fallback.frozen:
            A0, B0 = _jacobians(system, system.initial_mean[None])
            try:
                self.K_frozen = lqr(A0[0], B0[0], self.Q, self.R).K
            except DesignError as exc:
                raise type(exc)(f"{key}.fallback=frozen: the fallback, CE-LQR at the "
                                f"prior mean, cannot be designed: {exc}") from exc
        self.objective = Objective(cost.replace(uncertainty_weight=0.0))
        self.reset()

    @classmethod
    def from_plant(cls, *, system, filter, cost: Cost, fallback, discount, iterations: int,
                   rtol: float) -> CESDRE:
        """``conf/policy/ce_sdre.yaml`` (the home of its settings)."""
        return cls(system, cost, fallback=fallback, discount=discount, iterations=iterations,
                   rtol=rtol)

    def details(self) -> dict:
        return {"fallback": self.fallback.value, "discount": self.discount}

    def reset(self) -> None:
        super().reset()  # a run starts cold: its numbers must not depend on the run before
        self._warm: Tensor | None = None
        self._split: list[int] | None = None

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        A, B = _jacobians(self.system, mean)
        split = batched.held(A, B, HELD_ATOL) if self.discount is None else []
        warm = self._warm
        g = batched.stationary_gains(A, B, self.Q, self.R, split=split, discount=self.discount,
                                     iterations=self.iterations, rtol=self.rtol,
                                     warm=warm if warm is not None and split == self._split
                                     else None)
        self._warm, self._split = g.P, split
        K = self._trusted(g, self.K_frozen, f"policy {self.name}")
        return -(K @ mean[..., None].to(K.dtype))[..., 0]


class FullInformationSDRE(CESDRE):
    """The full-information floor of a plant whose best gain depends on its state: the CE-SDRE
    gain at the true state, u = −K(x_k)x_k (on the unknown-gain integrators, the law that knows
    b: u = −b y/(b² + R)); ``closed_loop`` passes it ``true_state``."""

    name = "full_information"
    fallback_key = "policy.full_information.fallback"
    needs_true_state = True

    def __init__(self, system, cost: Cost, **settings):
        super().__init__(system, cost, **settings)
        self.objective = Objective(cost, on_true_state=True)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        return super().__call__(true_state, cov)


def _node(settings: Mapping, name: str) -> dict:
    """A read-out's own node of the design's record, without the ``_target_`` that chose it."""
    return {k: v for k, v in settings[name].items() if k != "_target_"}


def _mv(M: Tensor, v: Tensor) -> Tensor:
    """M v for batches: (b, r, c), (b, c) -> (b, r)."""
    return (M @ v[..., None])[..., 0]


def _jacobians(system, mean: Tensor) -> tuple[Tensor, Tensor]:
    u0 = mean.new_zeros(mean.shape[0], system.input_dim)
    with torch.no_grad():
        return system.jac_f(mean, u0).double(), system.jac_f_u(mean, u0).double()
