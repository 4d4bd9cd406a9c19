"""Belief-space model predictive control: the expert baseline the paper calls cumbersome.

At every step, from the running filter's (x_{k|k-1}, Σ_{k|k-1}), :class:`BeliefMPC` minimises
the wide-sense cost over a horizon H,

    J(u_0..u_{H−1}) = Σ_{j<H} [x̂_jᵀQx̂_j + w·tr(QΣ_j) + u_jᵀRu_j] + V(x̂_H, Σ_H),

along the certainty-equivalence dynamics of the *same* filter (innovation zero: the mean
follows its prediction, the covariance its Riccati update, which is where the inputs buy
information), by torch autograd through the filter's dense step, every closed-loop trajectory
and every initialisation optimised together as one batch. It applies the first input of the
best plan and keeps the plan, shifted by one step, as the next step's warm start.

With ``probing`` ρ > 0 it is ``dual_mpc``, the field's current practice of dual MPC: each stage
also pays −ρ·½ log det(Σ_pred Σ⁺⁻¹), the information its measurement brings (by the matrix
determinant lemma ½[log det S − log det Σv], S the innovation covariance), so a plan that probes
is credited for what it teaches the filter; ρ is a weight to tune (too small idles at b̂ = 0, too
large over-probes), on validation seeds (:func:`deepksoc.evaluation.tuning.tune`).

The terminal V is the certainty-equivalence LQR's cost-to-go x̂ᵀPx̂ + w·tr(PΣ) (P the plant's
Riccati solution for Q, R at the prior mean; ``terminal: ce_lqr``), the lifted model's
(``terminal: lifted``: Ψ(η)ᵀ P_M Ψ(η), the cost of its LQR gain over ``terminal_steps`` steps
of the lifted dynamics, designed for the same Q, R, w), or nothing (``none``).

The objective is non-convex (the eKF's Jacobians switch at the paper's ELU kink), so several
initialisations run side by side: the warm start, the CE-LQR gain rolled out along the same
dynamics, zero, and optional random perturbations of the warm start; each trajectory keeps its
best plan over every start and iterate, so a step's plan is never worse than its warm start on J.
"""

from __future__ import annotations

import functools
import math
import time

import torch
from torch import Tensor

from deepksoc import _linalg, checks, compiling, design, info_state, models, systems
from deepksoc.compiling import CompileMode
from deepksoc.costs import Cost, Objective, quadratic, trace_product
from deepksoc.errors import ConfigError
from deepksoc.filters import BeliefFilter, Gaussian
from deepksoc.options import Start, Terminal
from deepksoc.simulate.policy import Policy, PolicyRecord


class BeliefMPC(Policy):
    """Receding-horizon minimisation of the wide-sense cost along the filter's CE dynamics.

    Args (``conf/policy/mpc.yaml`` is the home of their values; the evaluation passes the
    system, its filter and the cost, whose Q, R and w are the stage cost's):
        system, filter: the plant and the filter the loop runs (a Gaussian one: its CE
            dynamics are the plan's).
        cost: the :class:`~deepksoc.costs.Cost` of the stages.
        horizon: H, the planned steps.
        iterations: optimiser steps per closed-loop step (a fixed budget).
        optimizer: a ``torch.optim`` class or partial taking the parameters (Adam, LBFGS, ...).
        terminal: ``ce_lqr``, ``lifted`` or ``none`` (:class:`~deepksoc.options.Terminal`).
        model: the lifted model file of ``terminal: lifted`` (null otherwise).
        terminal_steps: the lifted terminal's tail length M.
        starts: the initialisations (:class:`~deepksoc.options.Start` names), each optimised.
        random_starts: further starts: the warm start plus Gaussian noise of std
            ``random_scale``, drawn from a generator seeded by ``seed`` at each run's start.
        u_min, u_max: optional input bounds (projected after every optimiser step).
        compile: the objective and its gradient fused by ``torch.compile`` (True; 'auto': the
            same, falling back to the eager objective with a warning if compilation fails;
            False: eager). Compiled, the objective runs on the unrolled backend of
            :mod:`deepksoc._linalg` (the same numbers to rounding); its kernels are kept in
            inductor's on-disk cache, so a later process on the machine compiles only the
            trace (docs/speed.md).
        probing: ρ on each stage's information gain (module docstring); 0, the MPC, unless
            ``conf/policy/dual_mpc.yaml`` sets it.
    """

    name = "mpc"

    def __init__(self, *, system, filter: BeliefFilter, cost: Cost, horizon: int,
                 iterations: int, optimizer, terminal: Terminal | str, model: str | None,
                 terminal_steps: int, starts, random_starts: int, random_scale: float,
                 u_min: float | None, u_max: float | None, seed: int, compile: CompileMode,
                 probing: float = 0.0):
        checks.positive_int("policy.mpc.horizon", horizon)
        checks.positive_int("policy.mpc.terminal_steps", terminal_steps)
        checks.count("policy.mpc.iterations", iterations)
        checks.count("policy.mpc.random_starts", random_starts)
        if random_starts and not (math.isfinite(random_scale) and random_scale > 0):
            raise ConfigError(f"policy.mpc.random_scale must be finite and > 0 with random "
                              f"starts, got {random_scale!r}")
        if u_min is not None and u_max is not None and not u_min < u_max:
            raise ConfigError(f"policy.mpc.u_min must be below policy.mpc.u_max, got {u_min} "
                              f"and {u_max}")
        self.system = system
        self.probing = checks.finite_number(f"policy.{self.name}.probing", probing, minimum=0.0)
        # a tensor, not a float, in the stages: a compiled kernel takes it as an input, so one
        # compilation serves every ρ a tuning tries (a float was a constant of the graph: each ρ
        # compiled anew)
        self._probing = torch.tensor(self.probing, dtype=system.dtype)
        self.planning_filter = filter.certainty_equivalent()
        self.record = PolicyRecord(filter=filter)
        self.cost = cost
        self.Q = cost.state_weight(system.state_dim)
        self.R = cost.input_weight(system.input_dim)
        self.horizon, self.iterations = int(horizon), int(iterations)
        self.optimizer = optimizer
        self.w = cost.uncertainty_weight
        self.terminal = checks.option(Terminal, "policy.mpc.terminal", terminal)
        self.starts = [checks.option(Start, "policy.mpc.starts", s) for s in starts]
        if not self.starts and not random_starts:
            raise ConfigError("policy.mpc.starts: at least one initialisation (warm, ce_lqr, "
                              "zero) or policy.mpc.random_starts > 0")
        self.random_starts, self.random_scale = int(random_starts), float(random_scale)
        self.u_min, self.u_max, self.seed = u_min, u_max, int(seed)
        self.objective = Objective(cost)
        ce = design.ce_gain(system, cost)
        self.K_ce = ce.K
        self._terminal_cost = self._build_terminal(ce, model, int(terminal_steps))
        self.compile = compiling.check_mode(compile, "policy.mpc.compile")
        self._compiled, self.compile_seconds = None, 0.0
        if compile and compiling.unrollable(system, compile, "policy.mpc.compile"):
            self._compiled = _CompiledObjective(self)
        self.reset()

    def details(self) -> dict:
        return {"horizon": self.horizon, "iterations": self.iterations, "w": self.w,
                "terminal": self.terminal.value, "starts": "+".join(s.value for s in self.starts),
                **({"probing": self.probing} if self.probing else {})}

    def reset(self) -> None:
        """Forget the warm start and restart the random starts' generator (a new run)."""
        self._plan: Tensor | None = None
        self._rows = 0  # the compiled kernels' least batch (:meth:`plan` sets it)
        self._generator = torch.Generator().manual_seed(self.seed)

    # the policy --------------------------------------------------------------------------

    def prepare(self, mean: Tensor, cov: Tensor) -> None:
        """Compile the objective's kernels for this run's batch before the loop times the
        policy (every step's plan runs the same kernels: :meth:`plan`); the time it took in
        :attr:`compile_seconds`. Nothing to do eagerly."""
        if self._compiled is None:
            return
        start = time.perf_counter()
        self.plan(mean, cov)
        self.compile_seconds = time.perf_counter() - start
        self.reset()

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        B, m = mean.shape[0], self.system.input_dim
        if self._plan is None or self._plan.shape[0] != B:
            warm = None
        else:  # shift by one; the last input repeated
            warm = torch.cat([self._plan[:, 1:], self._plan[:, -1:]], 1)
        plan, _ = self.plan(mean, cov, warm)
        self._plan = plan
        return plan[:, 0].reshape(B, m)

    def plan(self, mean: Tensor, cov: Tensor, warm: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """The best plan (B, H, m) from every start and iterate, and its objective J (B,).

        ``warm`` (B, H, m): the warm start (None: the CE-LQR rollout stands in for it)."""
        B, H, m = mean.shape[0], self.horizon, self.system.input_dim
        mean, cov = mean.detach().to(self.system.dtype), cov.detach().to(self.system.dtype)
        ce = self.ce_lqr_plan(mean, cov)
        if warm is None:
            warm = ce
        checks.shape("warm", warm, (B, H, m))
        candidates = []
        for s in self.starts:
            if s is Start.warm:
                candidates.append(warm)
            elif s is Start.ce_lqr and not (Start.warm in self.starts and warm is ce):
                candidates.append(ce)
            elif s is Start.zero:
                candidates.append(torch.zeros_like(warm))
        for _ in range(self.random_starts):
            noise = torch.randn(warm.shape, generator=self._generator, dtype=warm.dtype)
            candidates.append(warm + self.random_scale * noise)
        S = len(candidates)
        # the compiled kernels padded to the rows of the most starts a plan has, so that the
        # first step (the warm start is the CE rollout: one start fewer) runs the same kernels
        self._rows = B * (len(self.starts) + self.random_starts)
        u = self._project(torch.stack(candidates, 0).reshape(S * B, H, m)).clone()
        means, covs = mean.repeat(S, 1), cov.repeat(S, 1, 1)
        best_u, best_j = u.clone(), torch.full((S * B,), math.inf, dtype=u.dtype)

        def record(j: Tensor, u_now: Tensor) -> None:
            better = torch.isfinite(j) & (j < best_j)
            best_j[better] = j[better]
            best_u[better] = u_now[better]

        u.requires_grad_(True)
        opt = self.optimizer([u])

        def closure():
            opt.zero_grad()
            j, grad = self._value_and_gradient(means, covs, u.detach())
            record(j, u.detach())
            # a plan that made the filter diverge must not poison the others' steps
            u.grad = torch.nan_to_num_(grad, nan=0.0, posinf=0.0, neginf=0.0)
            return torch.where(torch.isfinite(j), j, torch.zeros_like(j)).sum()

        for _ in range(self.iterations):
            opt.step(closure)
            with torch.no_grad():
                u.copy_(self._project(u))
        with torch.no_grad():
            record(self._value(means, covs, u.detach()), u.detach())
        best_j, pick = best_j.reshape(S, B).min(0)
        plans = best_u.reshape(S, B, H, m)[pick, torch.arange(B)]
        # every start diverged: fall back on the CE-LQR rollout, its cost marking the failure
        none = ~torch.isfinite(best_j)
        plans[none] = ce[none]
        return plans.detach(), best_j

    # the objective -----------------------------------------------------------------------

    def objective_of(self, mean: Tensor, cov: Tensor, u: Tensor) -> Tensor:
        """J (B,) of plans u (B, H, m) from (x̂, Σ) (B, n), (B, n, n), differentiable in u
        (eager, on the dense backend)."""
        total, mean, cov = self._stages(_linalg.DENSE, mean, cov, u)
        return total + self._terminal_cost(mean, cov)

    def _value_and_gradient(self, mean: Tensor, cov: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """J (B,) of plans u (B, H, m) and the gradient in u of the sum of the finite J: by
        the compiled stages where configured, by autograd through :meth:`objective_of`
        otherwise."""
        out = self._try_compiled(lambda: self._compiled(mean, cov, u, self._rows))
        if out is not None:
            return out
        with torch.enable_grad():
            u = u.detach().requires_grad_(True)
            j = self.objective_of(mean, cov, u)
            loss = torch.where(torch.isfinite(j), j, torch.zeros_like(j)).sum()
            (grad,) = torch.autograd.grad(loss, u)
        return j.detach(), grad

    def _value(self, mean: Tensor, cov: Tensor, u: Tensor) -> Tensor:
        """:meth:`objective_of` by the compiled stages where configured."""
        out = self._try_compiled(lambda: self._compiled.value(mean, cov, u, self._rows))
        return self.objective_of(mean, cov, u) if out is None else out

    def _try_compiled(self, call):
        """``call()`` on the compiled objective, or None without one; a compilation that fails
        under compile='auto' warns and leaves the eager objective for the rest of the run."""
        if self._compiled is None:
            return None
        try:
            return call()
        except Exception as exc:  # noqa: BLE001 - compiler failures come in many types
            compiling.fall_back(exc, self.compile, "planning with the eager objective")
            self._compiled = None
            return None

    def _stages(self, ops, mean: Tensor, cov: Tensor, u: Tensor):
        """The stages of plan u (B, k, m) from (x̂, Σ) on backend ``ops``: (their costs summed
        from zero (B,), x̂_k (B, n), Σ_k (B, n, n)); a whole plan's without the terminal."""
        Q, R, filt = self.Q, self.R, self.planning_filter
        total = torch.zeros(mean.shape[0], dtype=mean.dtype)
        for j in range(u.shape[1]):
            total = total + self.cost.belief_state_cost(mean, cov, Q) + quadratic(u[:, j], R)
            if self.probing:
                total = total - self._probing * self.information_gain(mean, cov, u[:, j])
            _, mean, cov = filt.transition(self.system, mean, cov, u[:, j], ops=ops)
        return total, mean, cov

    def information_gain(self, mean: Tensor, cov: Tensor, u: Tensor) -> Tensor:
        """½ log det(Σ_pred Σ⁺⁻¹) of the measurement the step takes under input u (B,): by the
        matrix determinant lemma ½[log det S − log det Σv], S its innovation covariance (under
        current timing after the prediction with u)."""
        filt, belief = self.planning_filter, Gaussian(mean, cov)
        ahead = filt.predict(self.system, belief, u) if filt.timing == "current" else belief
        _, S = filt.innovation(self.system, ahead, u)
        noise = self.system.measurement_cov_at(ahead.mean, u)
        return 0.5 * (torch.logdet(S) - torch.logdet(noise))

    def ce_lqr_plan(self, mean: Tensor, cov: Tensor) -> Tensor:
        """u_j = −K x̂_j along the CE dynamics from (x̂, Σ): (B, H, m), no gradient."""
        out = []
        with torch.no_grad():
            for _ in range(self.horizon):
                u = self._project(-(mean @ self.K_ce.T))
                out.append(u)
                _, mean, cov = self.planning_filter.transition(self.system, mean, cov, u,
                                                               ops=_linalg.DENSE)
        return torch.stack(out, 1)

    def _project(self, u: Tensor) -> Tensor:
        if self.u_min is None and self.u_max is None:
            return u
        return u.clamp(self.u_min, self.u_max)

    def _build_terminal(self, ce, model_path: str | None, steps: int):
        n = self.system.state_dim
        if self.terminal is not Terminal.lifted and model_path is not None:
            raise ConfigError(f"policy.mpc.model is only read with policy.mpc.terminal=lifted "
                              f"(terminal is {self.terminal.value}); drop it")
        if self.terminal is Terminal.none:
            return lambda mean, cov: torch.zeros(mean.shape[0], dtype=mean.dtype)
        if self.terminal is Terminal.ce_lqr:
            held = set(ce.report.get("held_coordinates", []))
            keep = [i for i in range(n) if i not in held]
            P = torch.zeros(n, n, dtype=torch.float64)
            P[torch.tensor(keep)[:, None], torch.tensor(keep)[None, :]] = ce.P
            return functools.partial(_belief_quadratic, P, self.w)
        if model_path is None:
            raise ConfigError("policy.mpc.terminal=lifted needs policy.mpc.model: a lifted model "
                              "file")
        return _lifted_terminal(self, model_path, steps)


class _CompiledObjective:
    """J and its gradient in the plan from kernels fused by ``torch.compile``: a chunk of
    :data:`_CHUNK` stages of the objective and that chunk's vector-Jacobian product, chained
    over the horizon in Python (forward, then the reverse sweep; a shorter last chunk has its
    own pair). Compiling the whole horizon unrolled took minutes; a compiled function called
    under autograd pays its per-call overhead (≈0.3 ms, most of a small batch's time) forward
    and backward at every stage. The terminal cost's pull-back runs eagerly (one call)."""

    def __init__(self, mpc: BeliefMPC):
        compiling.raise_recompile_limit()
        chunk = functools.partial(mpc._stages, _linalg.SCALAR)  # u (B, k, m): k stages

        def pull_back(mean, cov, u, d_cost, d_mean, d_cov):
            _, vjp = torch.func.vjp(chunk, mean, cov, u)
            return vjp((d_cost, d_mean, d_cov))

        options = dict(fullgraph=True, dynamic=False, options=compiling.PARALLEL_OPTIONS)
        self.chunk, self.pull_back = (torch.compile(f, **options) for f in (chunk, pull_back))
        self.terminal = mpc._terminal_cost

    def value(self, mean: Tensor, cov: Tensor, u: Tensor, rows: int = 0) -> Tensor:
        """J (B,) of plans u (B, H, m) (the kernels' batch padded to at least ``rows``)."""
        B = mean.shape[0]
        return self._value(*_padded(B, mean, cov, u, rows=rows))[0][:B]

    def __call__(self, mean: Tensor, cov: Tensor, u: Tensor, rows: int = 0
                 ) -> tuple[Tensor, Tensor]:
        """J (B,) and the gradient in u (B, H, m) of the sum of the finite J."""
        B = mean.shape[0]
        mean, cov, u = _padded(B, mean, cov, u, rows=rows)
        starts: list = []
        total, last = self._value(mean, cov, u, starts)
        # each trajectory's J weighted 1, or 0 where it is not finite (and on the padding)
        weight = torch.isfinite(total).to(total.dtype)
        weight[B:] = 0.0
        _, vjp = torch.func.vjp(self.terminal, *last)
        d_mean, d_cov = (d.detach() for d in vjp(weight))
        grad = torch.empty_like(u)
        with torch.no_grad():
            for i in reversed(range(len(starts))):
                j = i * _CHUNK
                d_mean, d_cov, grad[:, j:j + _CHUNK] = self.pull_back(
                    *starts[i], u[:, j:j + _CHUNK], weight, *_dense(d_mean, d_cov))
        return total[:B], grad[:B]

    def _value(self, mean: Tensor, cov: Tensor, u: Tensor, starts: list | None = None):
        """J of plans u and the final belief; ``starts`` collects each chunk's first belief."""
        total = None
        with torch.no_grad():
            for j in range(0, u.shape[1], _CHUNK):
                mean, cov = _dense(mean, cov)
                if starts is not None:
                    starts.append((mean, cov))
                cost, mean, cov = self.chunk(mean, cov, u[:, j:j + _CHUNK])
                total = cost if total is None else total + cost
        return total + self.terminal(mean, cov).detach(), (mean, cov)


# stages per compiled call: fewer calls against longer compilation (docs/speed.md)
_CHUNK = 4
# the compiled kernels see batches padded to a power of two from this size on: a handful of
# shapes, each compiled once per machine (inductor's cache), serve every number of
# trajectories × starts (a dynamic batch dimension compiled slower and ran 35% slower)
_MIN_PADDED = 16


def _dense(*tensors: Tensor) -> list[Tensor]:
    """The tensors in row-major layout: a compiled chunk returns its beliefs in the layout
    inductor chose, and a kernel is specialised to its inputs' strides, so feeding them back
    as they came compiled every kernel two or three times (docs/speed.md)."""
    return [t.contiguous() for t in tensors]


def _padded(B: int, *tensors: Tensor, rows: int = 0) -> list[Tensor]:
    """The tensors (batch first) padded to the next power of two >= max(B, ``rows``,
    :data:`_MIN_PADDED`) with copies of their first row (finite wherever that trajectory is)."""
    size = max(_MIN_PADDED, 1 << (max(B, rows) - 1).bit_length())
    rows = torch.cat([torch.arange(B), torch.zeros(size - B, dtype=torch.long)])
    return [t[rows] for t in tensors]


def _lifted_terminal(mpc: BeliefMPC, path: str, steps: int):
    """V(x̂, Σ) = Ψ(η)ᵀ P_M Ψ(η): the lifted model's LQR gain (designed for the MPC's cost) run
    for M steps on the lifted dynamics, P_M = Σ_{j<M} (A−BK)ʲᵀ(𝒬 + KᵀRK)(A−BK)ʲ."""
    model = models.load_model(path)
    if model.state_dim != mpc.system.state_dim:
        raise ConfigError(f"policy.mpc.model {path}: state dimension {model.state_dim}, the "
                          f"system has {mpc.system.state_dim}")
    systems.check_recorded(models.recorded_system(model), mpc.system,
                           f"policy.mpc.model {path}", allow=False)
    if model.bilinear:
        raise ConfigError(f"policy.mpc.model {path}: a bilinear {model.kind} model; the terminal "
                          f"cost-to-go is that of a fixed gain on a model linear in u (model=dmd, "
                          f"or deep without model.bilinear)")
    gain = design.lifted_gain(model, mpc.cost, discount=None).K
    Qpsi, Rm = mpc.cost.lifted(model)
    with torch.no_grad():
        A, B = model.A.detach().double(), model.B.detach().double()
    closed = A - B @ gain
    stage = Qpsi + gain.T @ Rm @ gain
    P, power = torch.zeros_like(stage), torch.eye(A.shape[0], dtype=A.dtype)
    for _ in range(steps):
        P = P + power.T @ stage @ power
        power = closed @ power
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)

    def value(mean: Tensor, cov: Tensor) -> Tensor:
        psi = model.encode(info_state.encode_unchecked(mean, cov))
        return quadratic(psi, P)

    return value


def _belief_quadratic(P: Tensor, w: float, mean: Tensor, cov: Tensor) -> Tensor:
    return quadratic(mean, P) + w * trace_product(P, cov)
