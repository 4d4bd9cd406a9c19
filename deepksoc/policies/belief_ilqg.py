"""Belief-space iLQG with the measurement's spread in the backward pass (``belief_ilqg``).

The belief η = [x̂, vech L] moves as η⁺ = g(η, u) + G(η, u)ε, ε ~ N(0, I_p)
(:meth:`deepksoc.filters.GaussianFilter.belief_transition`): g the certainty-equivalence step,
G the spread of the next mean the step's measurement brings. iLQG (Todorov & Li 2005, the
belief-space form of van den Berg, Patil & Alterovitz, IJRR 2012) plans over ``horizon`` steps
on a local quadratic model of the value, whose expectation over ε adds to the Q-function

    ½ Σ_i G_iᵀ V_ηη G_i,    G_i the i-th column of G(η, u),

with its first and second derivatives in (η, u) — the term bsp-ilqg drops, and the one a probe
is valued by: where V is concave in the mean (a gain better known is worth more), the spread
pays. The stage cost ηᵀMη + uᵀRu is exact (the cost is quadratic in η); g and G are
differentiated by central differences (the filter's own step, batched over every
perturbation at once).

Receding horizon: each step plans from the current belief, from the previous plan shifted
(the warm start) and from ``probes`` (the first input ± c natural units of the lookahead,
:meth:`deepksoc.policies.lookahead.Lookahead.input_scale`: at b̂ = 0 on Åström–Helmersson, u = 0
is a stationary point of the plan by symmetry, and a start off it is how iLQG finds the probe),
keeps per trajectory the plan of least expected cost (the CE rollout's plus the spread terms),
and applies its first input.
"""

from __future__ import annotations

import functools
import math

import torch
from torch import Tensor

from deepksoc import checks, info_state
from deepksoc.compiling import (
    CompileMode,
    batch_last_dynamic,
    check_mode,
    fall_back,
    raise_recompile_limit,
    unrollable,
)
from deepksoc.costs import Cost, Objective, quadratic
from deepksoc.errors import ConfigError
from deepksoc.filters import BeliefFilter, Gaussian, GaussianFilter
from deepksoc.policies.common import StepCounted
from deepksoc.policies.lookahead import Lookahead, NoValue, innovation_factor
from deepksoc.simulate import kernels, transitions
from deepksoc.simulate.policy import PolicyRecord
from deepksoc.systems.base import System

SECOND_STEP = 1e-4  # ≈ ε^¼ of float64
# Under compile='auto' a call of this many beliefs or more runs the fused steps: a call plans
# some 1700 filter steps a belief (13 perturbations × 10 stages × ~13 passes on the unknown
# gain), so a compilation (seconds, kept on disk) pays back within a benchmark row, while the
# handfuls of beliefs of a test stay eager.
AUTO_COMPILE_MIN_BATCH = 64


class BeliefILQG(StepCounted):
    """Receding-horizon belief iLQG (module docstring).

    Args (``conf/policy/belief_ilqg.yaml`` is the home of their values):
        system, filter, cost: the plant, the loop's (Gaussian) filter, the stage cost.
        horizon: H, the planned steps.
        iterations: iLQG iterations per start and step.
        probes: the extra starts' first inputs, natural units (each tried with both signs).
        regularisation: μ added to Q_uu until it is positive definite (relative to its scale).
        steps: the line search's step sizes α, largest first.
        run_horizon: the run's length (None: stationary; the plan's last stage is then valued
            by nothing beyond the stage cost).
        second_order: add the dynamics' own curvature V_x·g_zz to the Q-function (DDP): on
            Åström–Helmersson the value of learning b enters only through the bilinear b̂·u of
            the mean's step, whose second derivative iLQG's Gauss–Newton model drops.
        difference: the central differences' step, relative to each coordinate's scale.
        compile: the model's filter steps (g and G, and DDP's CE steps) fused by torch.compile
            (:func:`deepksoc.simulate.transitions.spread_eta_step`: the same arithmetic to
            rounding, 4-5x faster), never (False), or 'auto': where the system unrolls and a
            call has at least AUTO_COMPILE_MIN_BATCH beliefs.
    """

    name = "belief_ilqg"

    def __init__(self, *, system: System, filter: BeliefFilter, cost: Cost, horizon: int,
                 iterations: int, probes: list[float], regularisation: float, steps: list[float],
                 run_horizon: int | None, second_order: bool, compile: CompileMode,
                 difference: float = 1e-5):
        key = f"policy.{self.name}"
        self.filter: GaussianFilter = filter.certainty_equivalent()
        self.system, self.cost = system, cost
        self.H = checks.positive_int(f"{key}.horizon", horizon)
        self.iterations = checks.integer(f"{key}.iterations", iterations, minimum=1)
        self.probes = [checks.finite_number(f"{key}.probes", c, minimum=0.0, strict=True)
                       for c in probes]
        self.mu = checks.finite_number(f"{key}.regularisation", regularisation, minimum=0.0)
        self.alphas = [checks.finite_number(f"{key}.steps", a, minimum=0.0, strict=True)
                       for a in steps]
        if not self.alphas:
            raise ConfigError(f"{key}.steps: at least one line-search step size")
        self.run_horizon = (None if run_horizon is None
                            else checks.positive_int(f"{key}.run_horizon", run_horizon))
        self.h = checks.finite_number(f"{key}.difference", difference, minimum=0.0, strict=True)
        if not isinstance(second_order, bool):
            raise ConfigError(f"{key}.second_order: true or false, got {second_order!r}")
        self.second_order = second_order
        self.compile = check_mode(compile, f"{key}.compile")
        self._unrolls = unrollable(system, self.compile, f"{key}.compile")
        self._fused = False  # this call's choice (:meth:`__call__`)
        self._stage_kernel = None
        n, m = system.state_dim, system.input_dim
        self.n, self.m, self.d = n, m, info_state.eta_dim(n)
        self.M = self._quadratic_form(lambda mean, cov: cost.belief_state_cost(mean, cov))
        Qn = cost.terminal_weight(n)
        self.M_end = self._quadratic_form(
            lambda mean, cov: quadratic(mean, Qn) + (Qn * cov).sum((-1, -2)))
        self.R = cost.input_weight(m)
        self._stage = torch.block_diag(2.0 * self.M, 2.0 * self.R)  # the stage cost's Hessian in z
        self.units = Lookahead(system=system, filter=filter, cost=cost,
                               value=NoValue(), depth=1, nodes=1, input_max=1.0, inputs=3,
                               inner_inputs=3, refine=0, discount=1.0, horizon=None)
        self.objective = Objective(cost)
        self.record = PolicyRecord(filter=filter)
        self.reset()

    @classmethod
    def from_plant(cls, *, system, filter, cost: Cost, **settings) -> BeliefILQG:
        """``conf/policy/belief_ilqg.yaml``."""
        return cls(system=system, filter=filter, cost=cost, **settings)

    def details(self) -> dict:
        return {"horizon": self.H, "iterations": self.iterations,
                "starts": 1 + 2 * len(self.probes)}

    def reset(self) -> None:
        super().reset()
        self._plan: Tensor | None = None

    # -- the model: stage cost, belief dynamics and their derivatives ---------------------------

    def _quadratic_form(self, q) -> Tensor:
        """M (d, d) with q(decode η) = ηᵀMη (exact: the state cost is quadratic in η)."""
        d = self.d
        eye = torch.eye(d, dtype=torch.float64)
        pairs = torch.stack([eye[i] + eye[j] for i in range(d) for j in range(d)])
        value = lambda eta: q(*info_state.decode_unchecked(eta))  # noqa: E731
        single = value(eye)
        both = value(pairs).reshape(d, d)
        return 0.5 * (both - single[:, None] - single[None, :])

    def dynamics(self, eta: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """(g(η, u) (B, d), G(η, u) (B, d, p)): the CE step and the spread of the next η per unit
        of the normalised innovation (the covariance part does not move with ε)."""
        if self._fused:
            g_t, G_t = self._fused_model(eta.T.contiguous(), u.T.contiguous())
            return g_t.T, G_t.permute(2, 0, 1)
        mean, cov = info_state.decode_unchecked(eta)
        filt, system = self.filter, self.system
        belief = Gaussian(mean, cov)
        current = filt.timing == "current"
        ahead = filt.predict(system, belief, u) if current else belief
        y_hat, S = filt.innovation(system, ahead, u)
        low = innovation_factor(S)
        B, p = y_hat.shape
        step = transitions.spread_step(filt)  # exact, or a tangent
        ys = torch.cat([y_hat[:, None], y_hat[:, None] + step * low.mT], 1).reshape(B * (1 + p), p)
        rep = lambda t: t.repeat_interleave(1 + p, 0)  # noqa: E731
        if current:
            upd, _ = filt.update(system, Gaussian(rep(ahead.mean), rep(ahead.cov)), rep(u), ys)
            nxt_mean, nxt_cov = upd.mean, upd.cov
        else:
            out = filt.transition(system, rep(mean), rep(cov), rep(u), ys)
            nxt_mean, nxt_cov = out.mean, out.cov
        nxt_mean = nxt_mean.reshape(B, 1 + p, self.n)
        g = info_state.encode_unchecked(nxt_mean[:, 0], nxt_cov.reshape(B, 1 + p, self.n, self.n)[:, 0])
        G = torch.zeros(B, self.d, p, dtype=eta.dtype)
        G[:, :self.n] = ((nxt_mean[:, 1:] - nxt_mean[:, :1]) / step).mT
        return g, G

    def _model_t(self, eta_t: Tensor, u_t: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`dynamics` batch last: η (d, N), u (m, N) -> g (d, N), G (d, p, N)."""
        if self._fused:
            return self._fused_model(eta_t, u_t)
        g, G = self.dynamics(eta_t.T, u_t.T)
        return g.T, G.permute(1, 2, 0)

    def _fused_model(self, eta_t: Tensor, u_t: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`_model_t` by the compiled step (:func:`transitions.spread_eta_step`)."""
        n, d = self.n, self.d
        out = self._kernel("spread", eta_t, u_t)  # (d + n·p, N)
        N, p = out.shape[1], (out.shape[0] - d) // n
        G_t = out.new_zeros(d, p, N)
        G_t[:n] = out[d:].reshape(p, n, N).transpose(0, 1)
        return out[:d], G_t

    def _kernel(self, which: str, *args):
        """The compiled ``which`` step (:mod:`deepksoc.simulate.kernels`); under 'auto' a
        compilation that fails warns, and this call and the later ones run eagerly."""
        out, fused = kernels.run_kernel(self.system, self.filter, which, True, self.compile,
                                        *args)
        if not fused:
            self._unrolls = self._fused = False
        return out

    def _ce_step(self, eta: Tensor, u: Tensor) -> Tensor:
        """g(η, u) (B, d) alone: the CE step, without the measurement branches G needs."""
        if self._fused:
            return self._ce_t(eta.T.contiguous(), u.T.contiguous()).T
        mean, cov = info_state.decode_unchecked(eta)
        out = self.filter.transition(self.system, mean, cov, u, None)
        return info_state.encode_unchecked(out.mean, out.cov)

    def _ce_t(self, eta_t: Tensor, u_t: Tensor) -> Tensor:
        """:meth:`_ce_step` batch last: η (d, N), u (m, N) -> (d, N)."""
        if not self._fused:
            return self._ce_step(eta_t.T, u_t.T).T
        out = torch.empty_like(eta_t)
        self._kernel("ce", eta_t, u_t, out)
        return out

    def _points(self, z_t: Tensor, offsets: Tensor, scale_t: Tensor) -> tuple[Tensor, Tensor]:
        """The perturbed points z + offset_c ⊙ scale, batch last and point-major, η's rows and
        u's as tensors of their own (a kernel's inputs, never views of one storage): z (k, B),
        offsets (k, c), scale (k, B) -> η (d, c·B), u (m, c·B)."""
        d = self.d
        def part(rows: slice) -> Tensor:
            return (z_t[rows, None] + offsets[rows, :, None] * scale_t[rows, None]).flatten(1)
        return part(slice(0, d)), part(slice(d, None))

    def _linearised(self, z_t: Tensor, Vx_t: Tensor | None = None):
        """g, G and their Jacobians at z = (η, u) (k, B) by central differences, every
        perturbation in one batch, batch last: g (d, B), g_z (d, k, B), G (d, p, B),
        G_z (d, p, k, B), k = d + m; with ``Vx_t`` (d, B), also the Hessian (k, k, B) of
        φ = V_xᵀg in z (DDP's second-order term: :attr:`second_order`)."""
        k, B = z_t.shape
        d = self.d
        scale_t = self.h * z_t.abs().clamp_min(1e-3)
        eye = torch.eye(k, dtype=z_t.dtype)
        offsets = torch.cat([eye.new_zeros(k, 1), eye, -eye], 1)  # z, then z + h e_i, z − h e_i
        g_t, G_t = self._model_t(*self._points(z_t, offsets, scale_t))
        g_t, G_t = g_t.reshape(d, 1 + 2 * k, B), G_t.reshape(d, -1, 1 + 2 * k, B)
        two_h = 2 * scale_t
        dg = (g_t[:, 1:1 + k] - g_t[:, 1 + k:]) / two_h
        dG = (G_t[:, :, 1:1 + k] - G_t[:, :, 1 + k:]) / two_h
        out = (g_t[:, 0], dg, G_t[:, :, 0], dG)
        if Vx_t is None:
            return out
        return (*out, self._curvature(z_t, g_t[:, 0], Vx_t))

    def _curvature(self, z_t: Tensor, g0_t: Tensor, Vx_t: Tensor) -> Tensor:
        """The Hessian (k, k, B) of φ = V_xᵀg(z), batch last, by second differences of step
        w = ε^¼·max(|z|, 1) (rounding and truncation balanced), of the CE step alone (φ does not
        read G): z ± w_i e_i for H_ii, and z ± (w_i e_i + w_j e_j) for H_ij, whose sum less the
        axes' sums is 2 w_i w_j H_ij + O(w⁴) — two points a pair, as accurate as the four of the
        textbook rule."""
        k, B = z_t.shape
        d = self.d
        w = SECOND_STEP * z_t.abs().clamp_min(1.0)  # (k, B)
        eye = torch.eye(k, dtype=z_t.dtype)
        i, j = torch.triu_indices(k, k, 1)
        pair = eye[i] + eye[j]  # (pairs, k)
        offsets = torch.cat([eye, -eye, pair, -pair]).T  # (k, 2k + 2 pairs)
        phi = (self._ce_t(*self._points(z_t, offsets, w)).reshape(d, -1, B)
               * Vx_t[:, None]).sum(0)  # (2k + 2 pairs, B)
        phi0 = (g0_t * Vx_t).sum(0)
        axis = phi[:k] + phi[k:2 * k] - 2 * phi0  # w_i² H_ii + O(w⁴)
        n_pairs = len(i)
        paired = phi[2 * k:2 * k + n_pairs] + phi[2 * k + n_pairs:] - 2 * phi0
        H = z_t.new_zeros(k, k, B)
        H[range(k), range(k)] = axis / w ** 2
        H[i, j] = H[j, i] = (paired - axis[i] - axis[j]) / (2 * w[i] * w[j])
        return H

    # -- one plan -------------------------------------------------------------------------------

    def _rollout(self, eta0: Tensor, plan: Tensor, gains=None, ref=None, alpha: float = 1.0,
                 terminal: Tensor | None = None):
        """The CE rollout of ``plan`` (B, T, m) from η0 (B, d), with the feedback ``gains``
        (k (B, T, m), K (B, T, m, d)) about the reference ``ref`` (B, T + 1, d) if given:
        (η (B, T + 1, d), u (B, T, m), the stage cost (B,))."""
        etas, us = [eta0], []
        total = torch.zeros(eta0.shape[0], dtype=eta0.dtype)
        eta = eta0
        for j in range(plan.shape[1]):
            u = plan[:, j]
            if gains is not None:
                k, K = gains
                u = u + alpha * k[:, j] + (K[:, j] @ (eta - ref[:, j])[..., None])[..., 0]
            total = total + quadratic(eta, self.M) + quadratic(u, self.R)
            eta, _ = self.dynamics(eta, u)
            etas.append(eta)
            us.append(u)
        if terminal is not None:
            total = total + quadratic(eta, terminal)
        return torch.stack(etas, 1), torch.stack(us, 1), total

    def _backward(self, etas: Tensor, us: Tensor, terminal: Tensor):
        """The iLQG backward pass with the spread terms: the feedforward k (B, T, m), feedback
        K (B, T, m, d), and the spread's expected cost ½ Σ_j tr(G_jᵀ V_ηη G_j) (B,)."""
        B, T, m = us.shape
        d = self.d
        # batch last throughout: the products of these small matrices are then sums of (B,)
        # rows, a quarter of a batched matmul's time on (B, 6, 5) blocks (torch's bmm goes a
        # block at a time)
        Vx = 2.0 * (terminal @ etas[:, -1].T)  # (d, B)
        Vxx = (2.0 * terminal)[:, :, None].expand(d, d, B)
        ks, Ks = [None] * T, [None] * T
        spread = torch.zeros(B, dtype=etas.dtype)
        for j in reversed(range(T)):
            # the Q-function's derivatives in z = (η, u) as one block, sliced after
            z = torch.cat([etas[:, j], us[:, j]], 1).T  # (k, B)
            _, dg, G, dG, *H = self._linearised(z, Vx if self.second_order else None)
            k, K, Vx, Vxx, cost = self._stage_step(dg, G, dG, Vx, Vxx, z, *H)
            spread = spread + cost
            ks[j], Ks[j] = k.T, K.permute(2, 0, 1)
        return torch.stack(ks, 1), torch.stack(Ks, 1), spread

    def _stage_step(self, *args):
        """:func:`_backward_stage` of this policy's weights, compiled where the model's steps
        are (the products of its small blocks fused: at η of nine numbers they are most of a
        call eagerly)."""
        if not self._fused:
            return _backward_stage(self._stage, self.mu, *args)
        if self._stage_kernel is None:
            raise_recompile_limit()
            self._stage_kernel = batch_last_dynamic(torch.compile(
                functools.partial(_backward_stage, self._stage, self.mu), dynamic=None,
                fullgraph=True, options=kernels.COMPILE_OPTIONS))
        try:
            return self._stage_kernel(*args)
        except Exception as exc:  # noqa: BLE001 - compiler failures come in many types
            fall_back(exc, self.compile, "running the backward pass eagerly")
            self._unrolls = self._fused = False
            return _backward_stage(self._stage, self.mu, *args)

    def plan(self, eta0: Tensor, start: Tensor, steps_left: int | None) -> tuple[Tensor, Tensor]:
        """iLQG from the plan ``start`` (B, T, m): (the plan, its expected cost (B,)).

        Each line search and iteration runs on the trajectories still improving only: one
        whose plan a step size improved tries no smaller one, and one no step size improved has
        the same plan, gains and rollouts at the next iteration (it would fail again), so it is
        done — the same plans as running every trajectory to the end, at a fraction of the
        filter steps."""
        T = start.shape[1]
        terminal = self.M_end if steps_left is not None and steps_left + 1 <= T else \
            torch.zeros_like(self.M)
        plan = start.clone()
        etas, us, total = self._rollout(eta0, plan, terminal=terminal)
        k, K, spread = self._backward(etas, us, terminal)
        best = total + spread
        active = torch.arange(eta0.shape[0])
        for _ in range(self.iterations):
            improved = torch.zeros(len(active), dtype=torch.bool)
            for alpha in self.alphas:
                left = active[~improved]
                if len(left) == 0:
                    break
                e2, u2, t2 = self._rollout(eta0[left], plan[left], (k[left], K[left]), etas[left],
                                           alpha, terminal)
                k2, K2, s2 = self._backward(e2, u2, terminal)
                score = torch.where(torch.isfinite(t2 + s2), t2 + s2, torch.full_like(t2, math.inf))
                take = score < best[left]
                who = left[take]
                plan[who], k[who], K[who], etas[who] = u2[take], k2[take], K2[take], e2[take]
                best[who] = score[take]
                improved[(~improved).nonzero()[take, 0]] = True
            active = active[improved]
            if len(active) == 0:
                break
        return plan, best

    def __call__(self, mean: Tensor, cov: Tensor, true_state: Tensor | None = None) -> Tensor:
        mean, cov = mean.to(torch.float64), cov.to(torch.float64)
        steps_left = None
        if self.run_horizon is not None:
            k = self._take_step(self.run_horizon, f"policy.{self.name}.run_horizon")
            steps_left = self.run_horizon - k - 1
        T = self.H if steps_left is None else max(1, min(self.H, steps_left + 1))
        B = mean.shape[0]
        self._fused = self._unrolls and (self.compile is True or (
            self.compile == "auto" and B >= AUTO_COMPILE_MIN_BATCH))
        eta0 = info_state.encode_unchecked(mean, cov)
        with torch.no_grad():
            warm = torch.zeros(B, T, self.m, dtype=torch.float64)
            if self._plan is not None and self._plan.shape[0] == B:
                shifted = self._plan[:, 1:1 + T]
                warm[:, :shifted.shape[1]] = shifted
            starts = [warm]
            unit = self.units.input_scale(mean, cov)  # (B, m)
            for c in self.probes:
                for sign in (1.0, -1.0):
                    s = warm.clone()
                    s[:, 0] = sign * c * unit
                    starts.append(s)
            best_plan, best_cost = None, None
            for s in starts:
                plan, cost = self.plan(eta0, s, steps_left)
                if best_plan is None:
                    best_plan, best_cost = plan, cost
                else:
                    better = cost < best_cost
                    best_plan = torch.where(better[:, None, None], plan, best_plan)
                    best_cost = torch.where(better, cost, best_cost)
            self._plan = best_plan
        return best_plan[:, 0]


def _backward_stage(stage: Tensor, mu: float, dg: Tensor, G: Tensor, dG: Tensor, Vx: Tensor,
                    Vxx: Tensor, z: Tensor, H: Tensor | None = None):
    """One stage of the backward pass, batch last: from g's and G's derivatives at z (k, B)
    (:meth:`BeliefILQG._linearised`) and the next stage's V_x (d, B), V_xx (d, d, B), the step's
    feedforward k (m, B) and feedback K (m, d, B), this stage's V_x and V_xx, and the spread's
    expected cost ½ tr(Gᵀ V_xx G) (B,); ``H`` (k, k, B), DDP's V_x·g_zz. The Q-function's
    derivatives in z = (η, u) are one block, sliced after; ``stage`` (k, k) is the stage cost's
    Hessian in z."""
    d = dg.shape[0]
    VG = _mm(Vxx, G)  # (d, p, B)
    spread = 0.5 * (G * VG).sum((0, 1))
    # the spread's derivatives Σ_i G_iᵀ V (∂G_i) and curvature Σ_i (∂G_i)ᵀ V (∂G_i)
    Qz = stage @ z + (dg * Vx[:, None]).sum(0) + (VG[:, :, None] * dG).sum((0, 1))
    VdG = (Vxx[:, :, None, None] * dG[None]).sum(1)  # (d, p, k, B)
    Qzz = stage[:, :, None] + (dg[:, :, None] * _mm(Vxx, dg)[:, None]).sum(0) \
        + (dG[:, :, :, None] * VdG[:, :, None]).sum((0, 1))
    if H is not None:  # DDP: V_x · (the dynamics' curvature)
        Qzz = Qzz + H
    Qx, Qu, Qxx, Qux = Qz[:d], Qz[d:], Qzz[:d, :d], Qzz[d:, :d]
    Quu = 0.5 * (Qzz[d:, d:] + Qzz[d:, d:].transpose(0, 1))
    lifted = _positive_definite(Quu.permute(2, 0, 1), mu)
    rhs = torch.cat([Qu[:, None], Qux], 1)  # (m, 1 + d, B)
    step = -(rhs / lifted[:, 0, 0] if Quu.shape[0] == 1 else
             torch.linalg.solve(lifted, rhs.permute(2, 0, 1)).permute(1, 2, 0))
    k, K = step[:, 0], step[:, 1:]  # (m, B), (m, d, B)
    a = (Quu * k[None]).sum(1) + Qu  # Q_uu k + Q_u (m, B)
    Vx = Qx + (K * a[:, None]).sum(0) + (Qux * k[:, None]).sum(0)
    KQux = (K[:, :, None] * Qux[:, None]).sum(0)  # Kᵀ Q_ux (d, d, B)
    Vxx = Qxx + (K[:, :, None] * _mm(Quu, K)[:, None]).sum(0) + KQux + KQux.transpose(0, 1)
    return k, K, Vx, 0.5 * (Vxx + Vxx.transpose(0, 1)), spread


def _mm(a: Tensor, b: Tensor) -> Tensor:
    """The product of batch-last matrices a (i, j, B) and b (j, l, ..., B): (i, l, ..., B)."""
    a = a.reshape(*a.shape[:2], *([1] * (b.dim() - 3)), a.shape[-1])
    return (a[:, :, None] * b[None]).sum(1)


def _positive_definite(A: Tensor, mu: float) -> Tensor:
    """A + λI with λ ≥ μ·scale the least that makes every A of the batch positive definite (its
    smallest eigenvalue lifted to μ·scale)."""
    m = A.shape[-1]
    eig = A[..., :1, 0] if m == 1 else torch.linalg.eigvalsh(A)  # one input: its own eigenvalue
    scale = eig.abs().max(-1).values.clamp_min(1e-12)
    lift = (mu * scale - eig[..., 0]).clamp_min(0.0)
    return A + lift[..., None, None] * torch.eye(m, dtype=A.dtype)
