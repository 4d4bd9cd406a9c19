"""An optimal ceiling where one can be computed: dynamic programming over a two-dimensional
Gaussian belief, with the filter's own belief transition and Gauss–Hermite quadrature over the
innovation, its policy run in the same closed loop as every other controller (``dp``).

The value lives on a tensor grid over two belief coordinates (bilinear interpolation, clamped
at the grid's edge: the grid's range is part of its resolution). Each backup minimises over a
grid of inputs, then (Åström–Helmersson) by golden-section search around the grid's best; the
policy, at the belief it is given, minimises the one-step lookahead on the value the same way.

* :class:`AstromHelmerssonDP`: the unknown-gain integrator y⁺ = y + b u + e (σ² = var e) under
  current timing, in Åström–Helmersson's normalised variables η = ŷ/σ, β = b̂/√P, ν = u√P/σ,
  where the exact filter (the eKF is exact here: f is linear in (y, b) for a known input) moves
  the belief as η⁺ = η + βν + √(1 + ν²) ε, β⁺ = β√(1 + ν²) + νε, ε ~ N(0, 1), and the loss of a
  step is E[y⁺²]/σ² = (η + βν)² + 1 + ν². Finite horizon: backward recursion; the value is even
  in η and in β (ν → −ν), so the grid covers η, β ≥ 0.
* :class:`ScalarBeliefDP`: any system with one state under either timing, on (x̂, log Σ): the
  filter's own update and prediction, y drawn from its innovation N(ŷ, S); the stage cost is the
  belief's expected cost Q(x̂² + Σ) + R u². Stationary problems: discounted value iteration
  (``discount``, stated in every report), iterated until the value moves by less than ``tol``.

A grid too coarse to mean anything (fewer than :data:`MIN_NODES` nodes on an axis, fewer than
:data:`MIN_QUADRATURE` quadrature nodes or :data:`MIN_INPUTS` inputs) is refused by its key.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import torch
from torch import Tensor

from deepksoc import checks
from deepksoc.costs import Cost, Objective
from deepksoc.errors import ConfigError
from deepksoc.filters import GaussianFilter
from deepksoc.policies.common import StepCounted
from deepksoc.policies.dual_laws import unknown_gain_sigma
from deepksoc.simulate.policy import Policy
from deepksoc.systems.base import System

log = logging.getLogger("deepksoc.policies.belief_dp")

MIN_NODES, MIN_QUADRATURE, MIN_INPUTS = 16, 5, 11
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def gauss_hermite(n: int) -> tuple[Tensor, Tensor]:
    """Nodes and weights of E f(ε), ε ~ N(0, 1) ≈ Σ w_i f(ε_i), exact for polynomials of degree
    up to 2n − 1."""
    x, w = np.polynomial.hermite_e.hermegauss(n)
    return torch.from_numpy(x), torch.from_numpy(w / w.sum())


def stretched(top: float, n: int, *, bottom: float = 0.0, density: float = 3.0) -> Tensor:
    """n nodes on [bottom, top], densest at ``bottom`` (sinh spacing: ``density`` 0 is uniform)."""
    t = torch.linspace(0.0, 1.0, n, dtype=torch.float64)
    if density > 0:
        t = torch.sinh(density * t) / math.sinh(density)
    return bottom + (top - bottom) * t


class Grid2D:
    """A tensor grid over two coordinates (a (na,), b (nb,), increasing) and bilinear
    interpolation of a table on it (na, nb), clamped at the edges."""

    def __init__(self, a: Tensor, b: Tensor):
        self.a, self.b = a.to(torch.float64), b.to(torch.float64)

    @property
    def points(self) -> tuple[Tensor, Tensor]:
        """Every node's two coordinates, flattened (na·nb,) each, a-major."""
        A, B = torch.meshgrid(self.a, self.b, indexing="ij")
        return A.reshape(-1), B.reshape(-1)

    def _cell(self, axis: Tensor, q: Tensor) -> tuple[Tensor, Tensor]:
        q = q.clamp(axis[0], axis[-1])
        i = (torch.searchsorted(axis, q.contiguous()) - 1).clamp(0, len(axis) - 2)
        lo, hi = axis[i], axis[i + 1]
        return i, (q - lo) / (hi - lo)

    def interpolate(self, table: Tensor, qa: Tensor, qb: Tensor) -> Tensor:
        i, s = self._cell(self.a, qa)
        j, t = self._cell(self.b, qb)
        nb = len(self.b)
        flat = table.reshape(-1)
        k = i * nb + j
        return ((1 - s) * ((1 - t) * flat[k] + t * flat[k + 1])
                + s * ((1 - t) * flat[k + nb] + t * flat[k + nb + 1]))


def minimise(q, inputs: Tensor, size: int, *, iterations: int = 0) -> tuple[Tensor, Tensor]:
    """(best input (size,), its value) of q(u (size,)) -> (size,) over the grid ``inputs``, then
    ``iterations`` golden-section steps in the two grid cells around the best."""
    values = torch.stack([q(torch.full((size,), float(u), dtype=torch.float64))
                          for u in inputs])  # (n_inputs, size)
    best, k = values.min(0)
    u = inputs[k]
    if iterations:
        step = inputs[1] - inputs[0] if len(inputs) > 1 else torch.tensor(1.0)
        lo, hi = u - step, u + step
        for _ in range(iterations):
            c, d = hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo)
            left = q(c) < q(d)
            lo, hi = torch.where(left, lo, c), torch.where(left, d, hi)
        mid = 0.5 * (lo + hi)
        fm = q(mid)
        better = fm < best
        u, best = torch.where(better, mid, u), torch.where(better, fm, best)
    return u, best


def _check_grid(prefix: str, *, nodes: dict[str, int], quadrature: int, inputs: int) -> None:
    for key, n in nodes.items():
        checks.integer(f"{prefix}.{key}", n, minimum=1)
        if n < MIN_NODES:
            raise ConfigError(f"{prefix}.{key}: {n} grid nodes are too coarse for the value to "
                              f"mean anything (at least {MIN_NODES}; the reports refine it to "
                              f"show convergence)")
    checks.integer(f"{prefix}.quadrature", quadrature, minimum=1)
    if quadrature < MIN_QUADRATURE:
        raise ConfigError(f"{prefix}.quadrature: {quadrature} Gauss–Hermite nodes are too few "
                          f"(at least {MIN_QUADRATURE})")
    checks.integer(f"{prefix}.inputs", inputs, minimum=1)
    if inputs < MIN_INPUTS:
        raise ConfigError(f"{prefix}.inputs: {inputs} inputs are too few to minimise over (at "
                          f"least {MIN_INPUTS})")


class _BeliefDP(Policy):
    """What the belief DPs share: the input grid and its refinement, the quadrature nodes."""

    name = "dp"

    def _search_settings(self, key: str, cost: Cost, *, input_max: float, inputs: int,
                         quadrature: int, refine: int) -> None:
        checks.finite_number(f"{key}.input_max", input_max, minimum=0.0)
        self.inputs = torch.linspace(-input_max, input_max, inputs, dtype=torch.float64)
        self.eps, self.weights = gauss_hermite(quadrature)
        self.refine = checks.integer(f"{key}.refine", refine, minimum=0)
        self.objective = Objective(cost.replace(uncertainty_weight=0.0))
        self.resolution = {"inputs": f"{inputs} on [−{input_max:g}, {input_max:g}]",
                           "quadrature": quadrature}


class AstromHelmerssonDP(StepCounted, _BeliefDP):
    """The optimal controller of the unknown-gain integrator over ``horizon`` steps, up to the
    grid (module docstring); step k of a run (counted from :meth:`reset`) acts with the value of
    horizon − k − 1 steps to go. A run longer than ``horizon`` is refused at the step past it."""


    def __init__(self, system: System, cost: Cost, *, horizon: int, eta_max: float,
                 beta_max: float, eta_nodes: int, beta_nodes: int, input_max: float, inputs: int,
                 quadrature: int, refine: int):
        key = "policy.dp"
        self.sigma = unknown_gain_sigma(system, self.name, pole=False)
        self.horizon = checks.positive_int(f"{key}.horizon", horizon)
        _check_grid(key, nodes={"eta_nodes": eta_nodes, "beta_nodes": beta_nodes},
                    quadrature=quadrature, inputs=inputs)
        for k, v in (("eta_max", eta_max), ("beta_max", beta_max)):
            checks.finite_number(f"{key}.{k}", v, minimum=0.0)
        self.grid = Grid2D(stretched(eta_max, eta_nodes), stretched(beta_max, beta_nodes))
        self._search_settings(key, cost, input_max=input_max, inputs=inputs,
                              quadrature=quadrature, refine=refine)
        self.resolution = {"eta": f"{eta_nodes} nodes on [0, {eta_max:g}]",
                           "beta": f"{beta_nodes} nodes on [0, {beta_max:g}]", **self.resolution}
        self.values = self._backward()
        self.reset()

    @classmethod
    def from_plant(cls, *, system, filter, cost: Cost, **grid) -> AstromHelmerssonDP:
        """``conf/policy/dp_ah.yaml`` (the home of the grid)."""
        return cls(system, cost, **grid)

    def details(self) -> dict:
        return {"horizon": self.horizon, **self.resolution}

    def q_value(self, V: Tensor, eta: Tensor, beta: Tensor, nu: Tensor) -> Tensor:
        """E[(η⁺)² + V(η⁺, β⁺)] under input ν (all (M,)), V the value one step on."""
        grow = torch.sqrt(1.0 + nu * nu)
        mean = eta + beta * nu
        eta_next = mean[:, None] + grow[:, None] * self.eps
        beta_next = (beta * grow)[:, None] + nu[:, None] * self.eps
        ahead = self.grid.interpolate(V, eta_next.abs(), beta_next.abs()) @ self.weights
        return mean * mean + 1.0 + nu * nu + ahead

    def _backward(self) -> Tensor:
        """V_s on the grid for s = 0 … horizon steps to go, (horizon + 1, n_eta, n_beta)."""
        eta, beta = self.grid.points
        shape = (len(self.grid.a), len(self.grid.b))
        V = [torch.zeros(shape, dtype=torch.float64)]
        for _ in range(self.horizon):
            nxt = V[-1]
            # refined here too: where b is well known (β large) the best ν = −η/β is far finer
            # than any grid a whole range of β can share
            _, best = minimise(lambda nu, nxt=nxt: self.q_value(nxt, eta, beta, nu), self.inputs,
                               len(eta), iterations=self.refine)
            V.append(best.reshape(shape))
        return torch.stack(V)

    def expected_loss(self, eta0: float, beta0: float) -> float:
        """The value of the whole horizon from (η₀, β₀), per step: E (1/N) Σ_{k=1..N} (y_k/σ)²."""
        t = torch.tensor([abs(eta0)], dtype=torch.float64), torch.tensor([abs(beta0)],
                                                                         dtype=torch.float64)
        return float(self.grid.interpolate(self.values[-1], *t)[0]) / self.horizon

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        k = self._take_step(self.horizon, "policy.dp.horizon", made="computed")
        V = self.values[self.horizon - k - 1]
        root = cov[:, 1, 1].clamp_min(1e-300).sqrt()
        eta, beta = mean[:, 0] / self.sigma, mean[:, 1] / root
        nu, _ = minimise(lambda n: self.q_value(V, eta, beta, n), self.inputs, len(eta),
                         iterations=self.refine)
        return (nu * self.sigma / root)[:, None]


class ScalarBeliefDP(_BeliefDP):
    """The discounted optimal controller of a one-state system over the belief (x̂, Σ), with
    ``filter``'s own transition (module docstring); the same at every step."""


    def __init__(self, system: System, filter: GaussianFilter, cost: Cost, *, discount: float,
                 mean_max: float, var_min: float, var_max: float, mean_nodes: int,
                 var_nodes: int, input_max: float, inputs: int, quadrature: int, refine: int,
                 tol: float, max_iterations: int):
        key = "policy.dp"
        if system.state_dim != 1 or system.input_dim != 1:
            raise ConfigError(f"{key}: the belief DP over (x̂, Σ) needs one state and one input; "
                              f"system '{system.name}' has {system.state_dim} states and "
                              f"{system.input_dim} inputs")
        if not isinstance(filter, GaussianFilter):
            raise ConfigError(f"{key}: the belief DP needs a Gaussian filter (its belief is "
                              f"(x̂, Σ)); got the {filter.title}")
        _check_grid(key, nodes={"mean_nodes": mean_nodes, "var_nodes": var_nodes},
                    quadrature=quadrature, inputs=inputs)
        self.discount = checks.finite_number(f"{key}.discount", discount, minimum=0.0)
        if not self.discount < 1:
            raise ConfigError(f"{key}.discount: must be < 1 for the value iteration to converge, "
                              f"got {discount}")
        if not 0 < var_min < var_max:
            raise ConfigError(f"{key}.var_min, var_max: need 0 < var_min < var_max, got "
                              f"{var_min}, {var_max}")
        self.system, self.filter = system, filter
        self.Q = float(cost.state_weight(1)[0, 0])
        self.R = float(cost.input_weight(1)[0, 0])
        half = stretched(mean_max, (mean_nodes + 1) // 2)
        self.grid = Grid2D(torch.cat([-half.flip(0), half[1:]]),
                           torch.linspace(math.log(var_min), math.log(var_max), var_nodes,
                                          dtype=torch.float64))
        self._search_settings(key, cost, input_max=input_max, inputs=inputs,
                              quadrature=quadrature, refine=refine)
        self.resolution = {"mean": f"{len(self.grid.a)} nodes on [−{mean_max:g}, {mean_max:g}]",
                           "variance": f"{var_nodes} log-spaced on [{var_min:g}, {var_max:g}]",
                           **self.resolution, "discount": self.discount}
        self.value, self.iterations = self._iterate(
            checks.finite_number(f"{key}.tol", tol, minimum=0.0),
            checks.positive_int(f"{key}.max_iterations", max_iterations))

    @classmethod
    def from_plant(cls, *, system, filter, cost: Cost, **grid) -> ScalarBeliefDP:
        """``conf/policy/dp_scalar.yaml`` (the home of the grid)."""
        return cls(system, filter.certainty_equivalent(), cost, **grid)

    def details(self) -> dict:
        return {"iterations": self.iterations, **self.resolution}

    def successors(self, mean: Tensor, var: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """The beliefs (x̂⁺, log Σ⁺) (M, G) after input u from (x̂, Σ) (M,), one per quadrature
        node of the innovation: the filter's own update and prediction (in the timing's order)."""
        f, system = self.filter, self.system
        M, G = len(mean), len(self.eps)
        belief = f.start(system, mean[:, None], var[:, None, None])
        uu = u[:, None]
        if f.timing == "current":
            belief = f.predict(system, belief, uu)
        y_hat, S = f.innovation(system, belief, uu)
        y = y_hat + S[:, :, 0].sqrt() * self.eps[None]  # (M, G)
        b = type(belief)(*(t.repeat_interleave(G, 0) for t in belief))
        uu = uu.repeat_interleave(G, 0)
        b, _ = f.update(system, b, uu, y.reshape(M * G, 1))
        if f.timing == "predicted":
            b = f.predict(system, b, uu)
        return b.mean.reshape(M, G), b.cov.reshape(M, G).clamp_min(1e-300).log()

    def _stage(self, mean: Tensor, var: Tensor, u: Tensor) -> Tensor:
        return self.Q * (mean * mean + var) + self.R * u * u

    def _iterate(self, tol: float, max_iterations: int) -> tuple[Tensor, int]:
        mean, logvar = self.grid.points
        var = logvar.exp()
        shape = (len(self.grid.a), len(self.grid.b))
        # the transition is time-invariant: each input's successors computed once
        nexts = [self.successors(mean, var, torch.full_like(mean, float(u))) for u in self.inputs]
        stages = [self._stage(mean, var, torch.full_like(mean, float(u))) for u in self.inputs]
        V = torch.zeros(shape, dtype=torch.float64)
        for it in range(1, max_iterations + 1):
            q = torch.stack([s + self.discount * (self.grid.interpolate(V, a, b) @ self.weights)
                             for s, (a, b) in zip(stages, nexts, strict=True)])
            new = q.min(0).values.reshape(shape)
            change = float((new - V).abs().max())
            V = new
            if change <= tol * max(1.0, float(V.abs().max())):
                return V, it
        log.warning("belief DP: value iteration stopped after %d iterations (change %.3g)",
                    max_iterations, change)
        return V, max_iterations

    def q_value(self, mean: Tensor, var: Tensor, u: Tensor) -> Tensor:
        a, b = self.successors(mean, var, u)
        return self._stage(mean, var, u) + self.discount * (
            self.grid.interpolate(self.value, a, b) @ self.weights)

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        m, var = mean[:, 0], cov[:, 0, 0]
        u, _ = minimise(lambda u: self.q_value(m, var, u), self.inputs, len(m),
                        iterations=self.refine)
        return u[:, None]
