"""Controllers that take the expectation over the next measurement: a scenario-tree lookahead.

Every planner that rolls the belief forward with the innovation set to zero (eq. 9) sees no value
in a probe: at b̂ = 0 on Åström–Helmersson's integrator the CE mean never moves. The value of
information lives in the spread of the next belief, which the filter's stochastic transition
holds (:meth:`deepksoc.filters.GaussianFilter.belief_transition`). :class:`Lookahead` branches
over it: at each step, for every candidate input u, the measurement of the step is drawn at the
K^p nodes of a Gauss–Hermite rule of the filter's own predictive distribution N(ŷ, S), the exact
filter update runs on every branch, and the branches' beliefs are valued

    Q(b, u) = ℓ(b, u) + γ Σ_j w_j V(b⁺_j(u)),    ℓ(b, u) = x̂ᵀQx̂ + tr(QΣ) + uᵀRu,

where V is a tail value (:class:`BeliefValue`: the lifted LQR's quadratic value Ψᵀ P Ψ of a
model and its gain file, a fitted value per time-to-go, or none), or, at depth 2, the same
minimisation one step further on every branch. The input is the minimiser over a grid of
candidates (tensor grid over the inputs, denser near 0, ± probes included) refined by
golden-section search around the grid's best: the search does not stop at u = 0, the
stationary point that symmetry makes of b̂ = 0.

The candidates are in the belief's own units of each input (``input_units: natural``): input j
scaled by √(tr QΣw / E_b[J_jᵀ Q J_j]), J_j = ∂f/∂u_j averaged over the belief's sigma points,
the input whose expected effect on the next state weighs as one step of process noise. Where
the effect of u is uncertain this is Åström–Helmersson's ν = u√P (at b̂ = 0), where it is known
the CE law's scale; a grid fixed in u would bound the input where the gain is nearly zero, and
a bound on a dual controller's input has a price (the 1986 law bounded at |u| ≤ 10 loses
0.55 per step at b₀ = 0).
"""

from __future__ import annotations

import itertools
import math
from abc import ABC, abstractmethod

import numpy as np
import torch
from torch import Tensor

from deepksoc import checks, info_state, models, systems
from deepksoc.costs import Cost, Objective, quadratic
from deepksoc.design import readouts
from deepksoc.errors import ConfigError, ModelFileError
from deepksoc.filters import BeliefFilter, Gaussian, GaussianFilter
from deepksoc.policies.common import StepCounted
from deepksoc.policies.lifted import FiniteHorizon
from deepksoc.simulate.policy import PolicyRecord
from deepksoc.systems.base import System

GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
BRANCHES = 2**18  # branches a call values at once (bounds its memory: Lookahead.__call__)
WIDEN = 10  # doublings of the candidates' range where the best lies on its edge (×1024 at most)


def gauss_hermite(nodes: int, dim: int = 1) -> tuple[Tensor, Tensor]:
    """The tensor-product rule of E f(ε), ε ~ N(0, I_dim): nodes (nodes^dim, dim) and weights
    (nodes^dim,) summing to 1, exact for polynomials of degree up to 2·nodes − 1 per coordinate."""
    x, w = np.polynomial.hermite_e.hermegauss(nodes)
    x, w = torch.from_numpy(x), torch.from_numpy(w / w.sum())
    grid = torch.stack([torch.stack(p) for p in itertools.product(x, repeat=dim)])
    weights = torch.stack([torch.stack(p).prod() for p in itertools.product(w, repeat=dim)])
    return grid.reshape(-1, dim), weights


def branches(filt: GaussianFilter, system: System, mean: Tensor, cov: Tensor, u: Tensor,
             nodes: Tensor) -> tuple[Tensor, Tensor]:
    """The beliefs after input u from (mean, cov), one per node ε_j of the normalised innovation:
    the filter's exact measured step with y_j = ŷ + L_S ε_j (its own predictive distribution;
    under current timing the prediction's). mean (B, n), cov (B, n, n), u (B, m), nodes (K, p)
    -> mean⁺ (B, K, n), cov⁺ (B, K, n, n).

    The eKF's and the UKF's measurement update take their gain and covariance from the belief
    before it alone: its mean is affine in y and its covariance does not depend on y. So the
    update runs once (:meth:`~deepksoc.filters.GaussianFilter.affine_update`: its ŷ, S and
    gain), and the K updated beliefs are that affine map at the nodes — the same beliefs, to
    rounding, at a fraction of the cost of K updates. Under current timing (the prediction
    first) they are the branches; under predicted timing each is then predicted with u (the
    prediction's Jacobians depend on the updated mean, so it runs on every branch)."""
    B, K = mean.shape[0], nodes.shape[0]
    n = mean.shape[1]
    belief = Gaussian(mean, cov)
    current = filt.timing == "current"
    ahead = filt.predict(system, belief, u) if current else belief
    if not filt.update_affine_in_y:
        y_hat, S = filt.innovation(system, ahead, u)
        low = innovation_factor(S)
        y = y_hat[:, None] + torch.einsum("bpq,kq->bkp", low, nodes.to(low))
        rep = lambda t: t.repeat_interleave(K, 0)  # noqa: E731
        out = filt.transition(system, rep(mean), rep(cov), rep(u), y.reshape(B * K, -1))
        return out.mean.reshape(B, K, n), out.cov.reshape(B, K, n, n)
    upd = filt.affine_update(system, ahead, u)
    spread = upd.gain @ innovation_factor(upd.S)  # (B, n, p): the updated mean per unit of ε
    updated = upd.mean[:, None] + torch.einsum("bnp,kp->bkn", spread, nodes.to(spread))
    cov_updated = upd.cov
    if current:
        return updated, cov_updated[:, None].expand(B, K, n, n)
    nxt = filt.predict(system, Gaussian(updated.reshape(B * K, n),
                                        cov_updated.repeat_interleave(K, 0)),
                       u.repeat_interleave(K, 0))
    return nxt.mean.reshape(B, K, n), nxt.cov.reshape(B, K, n, n)


def innovation_factor(S: Tensor) -> Tensor:
    """The lower Cholesky factor of the innovation covariances S (B, p, p), NaN where one is
    not positive definite; one measurement's is its standard deviation (no factorisation)."""
    if S.shape[-1] == 1:
        return torch.where(S > 0, S.clamp_min(0.0).sqrt(), torch.full_like(S, float("nan")))
    low, info = torch.linalg.cholesky_ex(S)
    return torch.where((info != 0)[:, None, None], torch.full_like(low, float("nan")), low)


class BeliefValue(ABC):
    """A value of beliefs (a tail of the lookahead): V(mean (..., n), cov (..., n, n), steps to
    go) -> (...); ``steps``: None for a stationary value."""

    @abstractmethod
    def __call__(self, mean: Tensor, cov: Tensor, steps: int | None) -> Tensor:
        ...

    def describe(self) -> str:
        return type(self).__name__

    def check(self, system: System) -> None:  # noqa: B027 - most values are of any system
        """Raise where the value was made for another system than ``system`` (the policy's)."""


class NoValue(BeliefValue):
    """V = 0: the lookahead's own tree is the whole horizon it sees."""

    def __call__(self, mean: Tensor, cov: Tensor, steps: int | None) -> Tensor:
        return mean.new_zeros(mean.shape[:-1])

    def describe(self) -> str:
        return "none"


class LiftedValue(BeliefValue):
    """The lifted LQR's quadratic value V(b) = Ψ(η)ᵀ M Ψ(η): the SOC design's own Riccati
    solution on the lifted model of ``model`` under the cost and discount its gain file ``gain``
    (by default beside it) records, the cost-to-go that design believes in; checked against the
    policy's system (:meth:`check`). A stationary design's M is
    :func:`deepksoc.design.readouts.value_matrix` (after the affine split, the relative value of
    the deviation from the cheapest equilibrium); a finite-horizon design's is its recursion's
    P_s with s steps to go (:meth:`~deepksoc.policies.lifted.FiniteHorizon.design`, made again
    from the model and the cost, and held to the file's gains), so the tail of a problem with a terminal
    cost is the design's own time-varying value. ``uncertainty_weight``: a stationary design's
    value at that w instead of the file's (the w the benchmark tuned for that design's row)."""

    def __init__(self, model: str, gain: str | None = None,
                 uncertainty_weight: float | None = None):
        self.model = models.load_model(model)
        gain = models.gain_path_for(model) if gain is None else gain
        blob = models.load_gain(gain, model_path=model)
        if not blob.get("cost"):
            raise ConfigError(f"lookahead value: the gain of {model} records no cost; design it "
                              f"again (python -m deepksoc.design model_path={model})")
        cost, design = Cost.from_record(blob["cost"]), blob.get("design", {})
        self.source = str(model)
        self.P = self.values = None
        finite = design.get("readout") == "finite_horizon"
        if uncertainty_weight is not None:  # the stationary design again at another w
            if finite:
                raise ConfigError(f"lookahead value: uncertainty_weight designs a stationary "
                                  f"value again; the finite-horizon value of {model} is its "
                                  f"file's design (w = {cost.uncertainty_weight:g})")
            cost = cost.replace(uncertainty_weight=checks.finite_number(
                "lookahead value: uncertainty_weight", uncertainty_weight, minimum=0.0))
        if finite:
            made = FiniteHorizon.design(self.model, cost, design)  # the file's settings
            saved = torch.as_tensor(blob["schedule"], dtype=torch.float64)
            if made.schedule.shape != saved.shape or not torch.allclose(
                    made.schedule, saved, rtol=1e-6, atol=1e-9 * float(saved.abs().max())):
                raise ModelFileError(f"lookahead value: the gains of {gain} are not the finite-"
                                     f"horizon design of {model} under the cost they record")
            self.values = made.values
        else:
            self.P = readouts.value_matrix(self.model, cost, discount=design.get("discount"))

    def check(self, system: System) -> None:
        systems.check_recorded(models.recorded_system(self.model), system,
                               f"lookahead value: model {self.source}", allow=False)

    def matrix(self, steps: int | None) -> Tensor:
        """M of the value with ``steps`` to go (None: a stationary lookahead's)."""
        if self.values is None:
            return self.P
        T = len(self.values) - 1
        if steps is None:
            raise ConfigError(f"lookahead value: the finite-horizon design of {self.source} "
                              f"values s steps to go; give the lookahead its horizon "
                              f"(policy.lookahead.horizon)")
        if steps > T:
            raise ConfigError(f"lookahead value: {self.source} was designed for a horizon of "
                              f"{T} steps (design.finite_horizon.horizon), asked for {steps} "
                              f"steps to go")
        return self.values[steps]

    def __call__(self, mean: Tensor, cov: Tensor, steps: int | None) -> Tensor:
        P = self.matrix(steps)
        lead = mean.shape[:-1]
        eta = info_state.encode_unchecked(mean, cov)  # a cov the branches share: factored once
        with torch.no_grad():
            psi = self.model.encode(eta.reshape(-1, eta.shape[-1]).double())
        return quadratic(psi, P).reshape(lead)

    def describe(self) -> str:
        kind = "lifted LQR value" if self.values is None else "lifted finite-horizon value"
        return f"{kind} of {self.source}"


class Lookahead(StepCounted):
    """u_k = argmin_u Q(b_k, u) over a scenario tree of ``depth`` steps (module docstring).

    Args (``conf/policy/lookahead.yaml`` is the home of their values):
        system, filter, cost: the plant, the loop's filter (a Gaussian one: its exact update
            on every branch) and the cost of the stages.
        value: the tail :class:`BeliefValue`.
        depth: 1 or 2 steps of branching.
        nodes: Gauss–Hermite nodes per measurement coordinate (K^p branches a step).
        input_max: the candidates span [−input_max, input_max] per input, ``inputs`` of them
            (odd: 0 is one), denser near 0; ``inner_inputs`` at the second step of depth 2.
        input_units: ``natural`` (the belief's own units: module docstring) or ``absolute``.
        refine: golden-section steps around the grid's best (0: none); ``inner_refine`` at the
            second step of depth 2.
        discount: γ of the tail (1: undiscounted).
        horizon: the run's length for a value per time-to-go (None: a stationary value).
    """

    name = "lookahead"

    def __init__(self, *, system: System, filter: BeliefFilter, cost: Cost, value: BeliefValue,
                 depth: int, nodes: int, input_max: float, inputs: int, inner_inputs: int,
                 refine: int, discount: float, horizon: int | None,
                 input_units: str = "natural", inner_refine: int = 0):
        key = f"policy.{self.name}"
        self.filter = filter.certainty_equivalent()
        self.system, self.cost = system, cost
        if not isinstance(value, BeliefValue):
            raise ConfigError(f"{key}.value: expected a deepksoc.policies.lookahead.BeliefValue, "
                              f"got {type(value).__name__}")
        value.check(system)
        self.value = value
        self.depth = checks.integer(f"{key}.depth", depth, minimum=1)
        if self.depth > 2:
            raise ConfigError(f"{key}.depth: 1 or 2 steps of branching, got {depth} (a tree of "
                              f"(inputs × nodes)^depth branches a step)")
        checks.integer(f"{key}.nodes", nodes, minimum=1)
        self.eps, self.weights = gauss_hermite(nodes, system.output_dim)
        checks.finite_number(f"{key}.input_max", input_max, minimum=0.0, strict=True)
        self.grid = _candidates(input_max, checks.integer(f"{key}.inputs", inputs, minimum=3),
                                system.input_dim)
        self.inner = _candidates(input_max, checks.integer(f"{key}.inner_inputs", inner_inputs,
                                                           minimum=3), system.input_dim)
        self.refine = checks.integer(f"{key}.refine", refine, minimum=0)
        self.inner_refine = checks.integer(f"{key}.inner_refine", inner_refine, minimum=0)
        self.discount = checks.finite_number(f"{key}.discount", discount, minimum=0.0)
        if not 0 < self.discount <= 1:
            raise ConfigError(f"{key}.discount: in (0, 1], got {discount}")
        self.horizon = None if horizon is None else checks.positive_int(f"{key}.horizon", horizon)
        self.Q = cost.state_weight(system.state_dim)
        self.R = cost.input_weight(system.input_dim)
        if input_units not in ("natural", "absolute"):
            raise ConfigError(f"{key}.input_units: natural or absolute, got {input_units!r}")
        self.natural = input_units == "natural"
        self.noise_weight = float((self.Q * system.process_cov).sum()) or 1.0
        self.objective = Objective(cost)
        self.record = PolicyRecord(filter=filter)
        self.reset()

    def input_scale(self, mean: Tensor, cov: Tensor) -> Tensor:
        """Each input's natural unit at each belief (B, m) (module docstring): 1 where
        ``input_units`` is absolute."""
        B, n, m = mean.shape[0], mean.shape[1], self.system.input_dim
        if not self.natural:
            return mean.new_ones(B, m)
        low, info = torch.linalg.cholesky_ex(cov)
        low = torch.where((info != 0)[:, None, None], torch.zeros_like(low), low)
        points = torch.cat([mean[:, None] + math.sqrt(n) * low.mT, mean[:, None] - math.sqrt(n) * low.mT], 1)
        u0 = mean.new_zeros(B * 2 * n, m)
        J = self.system.jac_f_u(points.reshape(-1, n), u0).reshape(B, 2 * n, n, m)
        effect = torch.einsum("bpim,ij,bpjm->bm", J, self.Q, J) / (2 * n)
        return torch.sqrt(self.noise_weight / effect.clamp_min(1e-12 * self.noise_weight))

    @classmethod
    def from_plant(cls, *, system, filter, cost: Cost, **settings) -> Lookahead:
        """``conf/policy/lookahead.yaml``."""
        return cls(system=system, filter=filter, cost=cost, **settings)

    def details(self) -> dict:
        return {"depth": self.depth, "branches": len(self.weights), "value": self.value.describe(),
                "inputs": self.grid.shape[0]}

    def _stage(self, mean: Tensor, cov: Tensor, u: Tensor) -> Tensor:
        return self.cost.belief_state_cost(mean, cov, self.Q) + quadratic(u, self.R)

    def _tail(self, mean: Tensor, cov: Tensor, steps: int | None) -> Tensor:
        """E over the branches' beliefs (B, K, n), (B, K, n, n) of V -> (B,)."""
        return self.discount * (self.value(mean, cov, steps) @ self.weights.to(mean))

    def q_values(self, mean: Tensor, cov: Tensor, u: Tensor, steps: int | None,
                 depth: int) -> Tensor:
        """Q(b, u) for beliefs (B, n), (B, n, n) and inputs u (B, m) over ``depth`` steps of
        branching, ``steps`` to go after this one (None: stationary) -> (B,)."""
        nxt_mean, nxt_cov = branches(self.filter, self.system, mean, cov, u, self.eps)
        B, K, n = nxt_mean.shape
        later = None if steps is None else steps - 1
        if steps == 0:  # the next belief is the last: its expected terminal cost
            Qn = self.cost.terminal_weight(n)
            ahead = (quadratic(nxt_mean, Qn) + (Qn * nxt_cov).sum((-1, -2))) @ self.weights.to(mean)
        elif depth == 1:
            ahead = self._tail(nxt_mean, nxt_cov, steps)
        else:
            flat_m, flat_c = nxt_mean.reshape(B * K, n), nxt_cov.reshape(B * K, n, n)
            best = self._minimum(flat_m, flat_c, self.inner, later, depth - 1,
                                 refine=self.inner_refine)[1]
            ahead = self.discount * (best.reshape(B, K) @ self.weights.to(best))
        return self._stage(mean, cov, u) + ahead

    def _minimum(self, mean: Tensor, cov: Tensor, grid: Tensor, steps: int | None, depth: int,
                 *, refine: int) -> tuple[Tensor, Tensor]:
        """(the best input (B, m), its Q (B,)) over the candidates ``grid`` (G, m), then ``refine``
        golden-section steps per input coordinate around the best."""
        B, G, m = mean.shape[0], grid.shape[0], grid.shape[1]
        rep = lambda t: t.repeat_interleave(G, 0)  # noqa: E731
        scale = self.input_scale(mean, cov)  # (B, m)
        u = (grid.to(mean)[None] * scale[:, None]).reshape(B * G, m)
        q = self.q_values(rep(mean), rep(cov), u, steps, depth).reshape(B, G)
        q = torch.where(torch.isfinite(q), q, torch.full_like(q, float("inf")))
        best_q, k = q.min(1)
        best = grid.to(mean)[k] * scale
        best, best_q, scale = self._widened(mean, cov, grid, steps, depth, best, best_q, k, scale)
        pair_mean, pair_cov = torch.cat([mean, mean]), torch.cat([cov, cov])  # c and d: one batch
        for j in range(m if refine else 0):
            step = _spacing(grid[:, j].unique(), best[:, j] / scale[:, j]) * scale[:, j]
            lo, hi = best[:, j] - step, best[:, j] + step

            def at(c, d, j=j, best=best):
                w = torch.cat([best, best])
                w[:, j] = torch.cat([c, d])
                value = self.q_values(pair_mean, pair_cov, w, steps, depth)
                value = torch.where(torch.isfinite(value), value, torch.full_like(value, float("inf")))
                return value[:len(c)], value[len(c):]

            for _ in range(refine):
                c, d = hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo)
                q_c, q_d = at(c, d)
                left = q_c < q_d
                lo, hi = torch.where(left, lo, c), torch.where(left, d, hi)
            mid = best.clone()
            mid[:, j] = 0.5 * (lo + hi)
            q_mid = self.q_values(mean, cov, mid, steps, depth)
            better = q_mid < best_q
            best = torch.where(better[:, None], mid, best)
            best_q = torch.where(better, q_mid, best_q)
        return best, best_q

    def _widened(self, mean, cov, grid, steps, depth, best, best_q, k, scale):
        """Where the grid's best candidate lies on its edge, the grid searched again at twice the
        range (up to :data:`WIDEN` times, while that improves and the best stays on the edge):
        the candidates' range is a search's, not a bound on the input — a state far from where
        the natural unit was taken (the unknown pole's runaway seeds) needs inputs beyond it.
        The best inputs, their Q and each belief's grid scale, updated in place (the caller's
        own tensors) and returned."""
        g = grid.to(mean)
        G, m = g.shape
        top = g.abs().max(0).values
        on_edge = (g[k].abs() >= top).any(-1)
        for _ in range(WIDEN):
            rows = on_edge.nonzero().flatten()
            if rows.numel() == 0:
                break
            wide = 2 * scale[rows]
            u = (g[None] * wide[:, None]).reshape(-1, m)
            q = self.q_values(mean[rows].repeat_interleave(G, 0), cov[rows].repeat_interleave(G, 0),
                              u, steps, depth).reshape(len(rows), G)
            q = torch.where(torch.isfinite(q), q, torch.full_like(q, float("inf")))
            q_best, k_wide = q.min(1)
            better = q_best < best_q[rows]
            taken = rows[better]
            scale[taken], best_q[taken] = wide[better], q_best[better]
            best[taken] = g[k_wide[better]] * wide[better]
            on_edge = torch.zeros_like(on_edge)
            on_edge[taken] = (g[k_wide[better]].abs() >= top).any(-1)
        return best, best_q, scale

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        mean, cov = mean.to(torch.float64), cov.to(torch.float64)
        steps = None
        if self.horizon is not None:
            k = self._take_step(self.horizon, f"policy.{self.name}.horizon")
            steps = self.horizon - k - 1
        # beliefs a chunk: the branches of one (beliefs × candidates × nodes, and × the inner
        # step's at depth 2) kept to about BRANCHES at once (light-dark's two measurements at 9
        # nodes and 41 inputs: 3.3 million branches, 22 GB, for 1000 beliefs at once)
        per_belief = self.grid.shape[0] * len(self.weights)
        if self.depth == 2:
            per_belief *= self.inner.shape[0] * len(self.weights)
        chunk = max(1, BRANCHES // per_belief)
        with torch.no_grad():
            u = torch.cat([self._minimum(m, c, self.grid, steps, self.depth, refine=self.refine)[0]
                           for m, c in zip(mean.split(chunk), cov.split(chunk), strict=True)])
        return u


def _candidates(top: float, count: int, m: int) -> Tensor:
    """``count`` values per input on [−top, top], denser near 0 (0 among them for an odd count),
    their tensor grid over m inputs (count^m, m)."""
    half = torch.sinh(3.0 * torch.linspace(0.0, 1.0, (count + 1) // 2, dtype=torch.float64))
    half = top * half / math.sinh(3.0)
    axis = torch.cat([-half.flip(0), half[1:]]) if count % 2 else torch.cat([-half.flip(0), half])
    return torch.cartesian_prod(*([axis] * m)).reshape(-1, m)


def _spacing(axis: Tensor, at: Tensor) -> Tensor:
    """The larger of the two grid gaps next to each value of ``at`` on the sorted ``axis``."""
    i = torch.searchsorted(axis, at.contiguous()).clamp(1, len(axis) - 1)
    gaps = axis[1:] - axis[:-1]
    left = gaps[(i - 1).clamp(0, len(gaps) - 1)]
    right = gaps[i.clamp(0, len(gaps) - 1)]
    return torch.maximum(left, right)
