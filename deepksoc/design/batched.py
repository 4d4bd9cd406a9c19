"""Riccati equations for a batch of frozen models, in torch: the read-outs that schedule on the
belief solve one per trajectory per step. From the second step on, each trajectory of a small
pair starts from its previous step's solution (:func:`newton_kleinman`: two or three Newton
steps where the belief moved a little); the first step, larger pairs (:data:`NEWTON_MAX_DIM`)
and any trajectory the warm start fails, by doubling.

:func:`sda` is the structured doubling algorithm (Chu, Fan & Lin, 2005) for the discrete
algebraic Riccati equation X = AᵀX(I + GX)⁻¹A + H, G = BR⁻¹Bᵀ, H = Q: each iteration doubles
the horizon the iterate stands for, so the error falls quadratically where the closed loop is
stable, with no stabilising initial gain to find (a Newton–Kleinman iteration needs one, and a
Stein equation per iteration). :func:`stationary_gains` splits the constant and the held
coordinates off as :func:`deepksoc.design.lqr.lqr` does (the affine formulation, the cheapest
equilibrium by its KKT system) or solves the discounted problem on all of Ψ, and says for each
trajectory whether its solution is one to trust: converged, finite, and with a stable closed
loop. What happens to the others is the caller's choice (a read-out's ``fallback``).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

SDA_ITERATIONS = 60
SDA_RTOL = 1e-12
NEWTON_STEPS = 8
# Newton–Kleinman's Lyapunov step is an n²-dimensional solve: beyond this many coordinates the
# doubling algorithm from nothing, whose cost grows as n³, is cheaper than the warm start
# (`scripts/bench_riccati.py`, 1000 pairs, one thread: warm / doubling 0.41 at n = 2, 0.54 at
# 3, 2.5 at 4, 6.5 at 8, 22 at 12)
NEWTON_MAX_DIM = 3
# A trajectory's solution is trusted only below this closed-loop spectral radius.
MAX_RADIUS = 1.0 - 1e-9
# The closed loop's stability certified by a power of it (:func:`radius_bound`): at most this
# many squarings, the norm of the power at most this
CERTIFY_SQUARINGS = 10
CERTIFY_NORM = 0.5
KKT_RTOL = 1e-8


class Gains(NamedTuple):
    """u = −K Ψ per trajectory: K (B, m, N); ``ok`` (B,) the trajectories whose Riccati
    solution converged to a stabilising one; ``radius`` (B,) their closed-loop spectral radius
    (a bound of it below :data:`MAX_RADIUS` where a power of the loop certifies it stable:
    :func:`radius_bound`; NaN where the solve failed; that of √γ(A − BK) for a discounted
    problem); P (B, k, k) the solution on the coordinates solved."""

    K: Tensor
    ok: Tensor
    radius: Tensor
    P: Tensor
    # after an affine split: the kept and split coordinates, and the cheapest equilibrium per
    # unit value of each split coordinate, z̄ = Z e, with its KKT multipliers Λ e (b, k, s)
    keep: list[int] | None = None
    split: list[int] | None = None
    Z: Tensor | None = None
    Lam: Tensor | None = None


def sda(A: Tensor, B: Tensor, Q: Tensor, R: Tensor, *, iterations: int = SDA_ITERATIONS,
        rtol: float = SDA_RTOL) -> tuple[Tensor, Tensor]:
    """The stabilising solution P (b, n, n) of P = AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q for a batch
    A (b, n, n), B (b, n, m), Q (n, n) or (b, n, n), R (m, m); and (b,) whether each converged
    (relative change below ``rtol`` within ``iterations``, every entry finite)."""
    b, n = A.shape[0], A.shape[-1]
    eye = torch.eye(n, dtype=A.dtype, device=A.device)
    G = B @ torch.linalg.solve(R, B.mT)
    H = Q.expand(b, n, n).clone()
    Ak = A.clone()
    change = torch.full((b,), float("inf"), dtype=A.dtype, device=A.device)
    # a singular I + GH ends that element's doubling: not converged (its caller falls back)
    broken = torch.zeros(b, dtype=torch.bool, device=A.device)
    idx = None  # the elements still doubling; None while that is all of them (no gathers)
    for _ in range(iterations):
        a, g, h = (Ak, G, H) if idx is None else (Ak[idx], G[idx], H[idx])
        # one LU of W for both right-hand sides (two solves factored it twice: 28% of their
        # time at n = 54, the eDMD's 55 coordinates on the paper's plant)
        lu, pivots, info = torch.linalg.lu_factor_ex(eye + g @ h)
        W_inv_a = torch.linalg.lu_solve(lu, pivots, a)
        W_inv_g = torch.linalg.lu_solve(lu, pivots, g)
        h_new = h + a.mT @ h @ W_inv_a
        h_new = 0.5 * (h_new + h_new.mT)
        g_new, a_new = g + a @ W_inv_g @ a.mT, a @ W_inv_a
        scale = torch.linalg.matrix_norm(h_new).clamp_min(1.0)
        step = torch.linalg.matrix_norm(h_new - h) / scale
        step = torch.nan_to_num(step, nan=float("inf"))
        if idx is None:
            Ak, G, H, change, broken = a_new, g_new, h_new, step, broken | (info != 0)
        else:
            Ak[idx], G[idx], H[idx], change[idx] = a_new, g_new, h_new, step
            broken[idx] |= info != 0
        active = (change > rtol) & ~broken
        if bool(active.all()):
            idx = None
            continue
        idx = active.nonzero().flatten()
        if idx.numel() == 0:
            break
    converged = (change <= rtol) & ~broken & torch.isfinite(H).flatten(1).all(1)
    return H, converged


def newton_kleinman(A: Tensor, B: Tensor, Q: Tensor, R: Tensor, P0: Tensor, *,
                    steps: int = NEWTON_STEPS, rtol: float = SDA_RTOL) -> tuple[Tensor, Tensor]:
    """The DARE's solution by Newton–Kleinman from P0 (b, n, n): each step the gain of the
    current P, and the Lyapunov (Stein) equation X = A_clᵀXA_cl + Q + KᵀRK of its closed loop
    solved exactly, as an n²-dimensional linear system. Quadratic from a start near the
    solution (the previous step's, where the belief moved a little); (b,) converged where the
    last step changed P by less than √rtol (its error then of order ``rtol``). From a start
    whose gain does not stabilise the pair it may diverge, or reach a solution that is not the
    stabilising one: :func:`stationary_gains` solves those afresh by :func:`sda`."""
    b, n = A.shape[0], A.shape[-1]
    eye = torch.eye(n * n, dtype=A.dtype, device=A.device)
    P = P0.clone()
    change = torch.full((b,), float("inf"), dtype=A.dtype, device=A.device)
    # quadratic convergence: a step that changes P by ε leaves an error of order ε²
    enough = rtol ** 0.5
    for _ in range(steps):
        idx = (change > enough).nonzero().flatten()  # those still moving
        if idx.numel() == 0:
            break
        a, bb, p = A[idx], B[idx], P[idx]
        K = gain(a, bb, R, p)
        closed = a - bb @ K
        M = Q + K.mT @ R @ K
        # row-major vec: vec(A_clᵀ X A_cl) = (A_clᵀ ⊗ A_clᵀ) vec(X)
        kron = torch.einsum("bki,blj->bijkl", closed, closed).reshape(-1, n * n, n * n)
        X = torch.linalg.solve_ex(eye - kron, M.reshape(-1, n * n, 1))[0].reshape(-1, n, n)
        X = 0.5 * (X + X.mT)
        scale = torch.linalg.matrix_norm(X).clamp_min(1.0)
        change[idx] = torch.nan_to_num(torch.linalg.matrix_norm(X - p) / scale, nan=float("inf"))
        P[idx] = X
    return P, (change <= enough) & torch.isfinite(P).flatten(1).all(1)


def gain(A: Tensor, B: Tensor, R: Tensor, P: Tensor) -> Tensor:
    """K = (R + BᵀPB)⁻¹BᵀPA for a batch: (b, m, n)."""
    BtP = B.mT @ P
    return torch.linalg.solve(R + BtP @ B, BtP @ A)


def radius_bound(M: Tensor, *, squarings: int = CERTIFY_SQUARINGS) -> Tensor:
    """An upper bound of max |λ(M)| for a batch (b, n, n) -> (b,) that decides stability as the
    radius itself does: ‖M^k‖_F^(1/k) (≥ ρ(M), as every norm of M^k is ≥ ρ(M)^k) at the first
    k = 2^j, j ≤ ``squarings``, where ‖M^k‖_F ≤ ½ — at most 2^(−1/k), below
    :data:`MAX_RADIUS` for every k up to 2^29 — and ρ(M) itself by the eigenvalues where no
    squaring brings the norm that low; NaN where M is not finite. A squaring is one batched
    product; the eigenvalues (a Hessenberg QR a matrix) cost 25 of them at 54 coordinates."""
    out = torch.full(M.shape[:1], float("nan"), dtype=M.dtype, device=M.device)
    idx = torch.isfinite(M).flatten(1).all(1).nonzero().flatten()
    power = M[idx]
    for j in range(1, squarings + 1):
        if idx.numel() == 0:
            return out
        power = power @ power
        norm = torch.linalg.matrix_norm(power)
        done = norm <= CERTIFY_NORM  # False where the powers overflowed (an unstable loop)
        if bool(done.any()):
            out[idx[done]] = norm[done] ** (0.5 ** j)
            idx, power = idx[~done], power[~done]
    if idx.numel():
        out[idx] = spectral_radius(M[idx])
    return out


def spectral_radius(M: Tensor) -> Tensor:
    """max |λ(M)| for a batch (b, n, n) -> (b,); NaN where M is not finite."""
    finite = torch.isfinite(M).flatten(1).all(1)
    out = torch.full(M.shape[:1], float("nan"), dtype=M.dtype, device=M.device)
    if bool(finite.any()):
        out[finite] = torch.linalg.eigvals(M[finite]).abs().amax(-1)
    return out


def solve(A: Tensor, B: Tensor, Q: Tensor, R: Tensor, *, warm: Tensor | None,
          iterations: int, rtol: float) -> tuple[Tensor, Tensor]:
    """The DARE for a batch: Newton–Kleinman from ``warm`` (b, n, n) where one is given (and n
    is small), the doubling algorithm for the trajectories it did not converge on, or all."""
    n = A.shape[-1]
    if warm is None or warm.shape != (A.shape[0], n, n) or n > NEWTON_MAX_DIM:
        return sda(A, B, Q, R, iterations=iterations, rtol=rtol)
    P, converged = newton_kleinman(A, B, Q, R, warm, rtol=rtol)
    return _afresh(A, B, Q, R, P, converged, ~converged, iterations, rtol)


def _afresh(A, B, Q, R, P, converged, redo, iterations, rtol):
    """P and converged with the trajectories ``redo`` solved again by the doubling algorithm."""
    cold = redo.nonzero().flatten()
    if cold.numel():
        Pc, cc = sda(A[cold], B[cold], Q, R, iterations=iterations, rtol=rtol)
        P, converged = P.clone(), converged.clone()
        P[cold], converged[cold] = Pc, cc
    return P, converged


def _stabilising(A, B, Q, R, *, warm, iterations, rtol, scale: float = 1.0):
    """(P, converged, K, closed-loop radius) of the DARE of (A, B), warm-started where ``warm``
    is given; a Newton start that converged to a solution whose closed loop is not stable (a
    start outside the stabilising set can reach another solution) is solved afresh."""
    P, converged = solve(A, B, Q, R, warm=warm, iterations=iterations, rtol=rtol)
    K = gain(A, B, R, P)
    radius = radius_bound(scale * (A - B @ K))
    if warm is not None:
        redo = converged & ~(radius < MAX_RADIUS)
        if bool(redo.any()):
            P, converged = _afresh(A, B, Q, R, P, converged, redo, iterations, rtol)
            K = gain(A, B, R, P)
            radius = radius_bound(scale * (A - B @ K))
    return P, converged, K, radius


def stationary_gains(A: Tensor, B: Tensor, Q: Tensor, R: Tensor, *, split: list[int],
                     discount: float | None, iterations: int = SDA_ITERATIONS,
                     rtol: float = SDA_RTOL, warm: Tensor | None = None) -> Gains:
    """The infinite-horizon LQR gain of Ψ⁺ = AΨ + B_b u for each trajectory b of a batch:
    A (N, N) or (b, N, N), B (b, N, m), cost ΨᵀQΨ + uᵀRu.

    Args:
        split: the coordinates split off (the constant first, if any, then the held ones: their
            rows of [A B] are [e_i, 0] on every trajectory); ``discount`` None solves on the
            others and adds the offset columns of the cheapest equilibrium (the design
            module's affine formulation), γ solves the discounted problem on all of Ψ (split
            ignored).
        warm: the Riccati solutions of the previous step (``Gains.P``), a Newton–Kleinman start.
    """
    b, N, m = B.shape
    A = A.expand(b, N, N)
    if discount is not None:
        g = float(discount) ** 0.5
        # the discounted problem's closed loop: √γ(A − BK)
        P, converged, K, radius = _stabilising(g * A, g * B, Q, R, warm=warm,
                                               iterations=iterations, rtol=rtol)
        return Gains(K, converged & (radius < MAX_RADIUS), radius, P)
    keep = [i for i in range(N) if i not in split]
    if not keep:  # every coordinate held: nothing the input moves, no solution to trust
        nan = torch.full((b,), float("nan"), dtype=A.dtype)
        return Gains(A.new_zeros(b, m, N), torch.zeros(b, dtype=torch.bool), nan,
                     A.new_zeros(b, 0, 0), keep, list(split))
    Az, Bz, Qz = A[:, keep][:, :, keep], B[:, keep], Q[keep][:, keep]
    P, converged, Kz, radius = _stabilising(Az, Bz, Qz, R, warm=warm, iterations=iterations,
                                            rtol=rtol)
    ok = converged & (radius < MAX_RADIUS)
    K = A.new_zeros(b, m, N)
    K[:, :, keep] = Kz
    Z = Lam = None
    if split:
        Z, U, Lam, consistent = cheapest_equilibria(Az, Bz, A[:, keep][:, :, split],
                                                    Qz, Q[keep][:, split], R)
        K[:, :, split] = -(U + Kz @ Z)
        ok &= consistent
    return Gains(K, ok, radius, P, keep, list(split), Z, Lam)


def relative_value(g: Gains, N: int) -> Tensor:
    """The stationary problem's cost-to-go as a quadratic form in Ψ (b, N, N): ΨᵀPΨ of a
    discounted solve; after an affine split, the relative value δᵀPδ − (Λe)ᵀδ of δ = z − Ze
    (e the split coordinates' values), whose linear term is what makes a finite horizon with
    this terminal cost choose the stationary policy's input (the equilibrium's telescoping
    multiplier term)."""
    if g.keep is None or not g.split:
        return g.P if g.keep is None else _embedded(g.P, g.keep, N)
    b, k, s = g.Z.shape
    D = g.P.new_zeros(b, k, N)  # δ = D Ψ
    D[:, :, g.keep] = torch.eye(k, dtype=g.P.dtype)
    D[:, :, g.split] = -g.Z
    E = g.P.new_zeros(s, N)  # e = E Ψ
    E[torch.arange(s), g.split] = 1.0
    cross = E.mT @ g.Lam.mT @ D  # Ψᵀ Eᵀ Λᵀ D Ψ = (Λe)ᵀδ
    return D.mT @ g.P @ D - 0.5 * (cross + cross.mT)


def _embedded(P: Tensor, keep: list[int], N: int) -> Tensor:
    idx = torch.tensor(keep)
    out = P.new_zeros(P.shape[0], N, N)
    out[:, idx[:, None], idx] = P
    return out


def cheapest_equilibria(Az: Tensor, Bz: Tensor, drift: Tensor, Qz: Tensor, q_c: Tensor,
                        R: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The batch version of :func:`deepksoc.design.lqr.cheapest_equilibrium`: for each split
    coordinate's unit value, argmin z̄ᵀQz̄ + 2qᵀz̄ + ūᵀRū s.t. (I − A)z̄ − Bū = a. Returns
    Z (b, n, s), U (b, m, s), the constraint's multipliers Λ (b, n, s) and (b,) whether the
    KKT system is consistent."""
    b, n, m = Bz.shape
    s = drift.shape[-1]
    kkt = Az.new_zeros(b, 2 * n + m, 2 * n + m)
    kkt[:, :n, :n] = 2 * Qz
    kkt[:, n:n + m, n:n + m] = 2 * R
    con = torch.cat([torch.eye(n, dtype=Az.dtype).expand(b, n, n) - Az, -Bz], -1)
    kkt[:, n + m:, :n + m] = con
    kkt[:, :n + m, n + m:] = con.mT
    rhs = torch.cat([(-2 * q_c).expand(b, n, s), Az.new_zeros(b, m, s), drift], 1)
    finite = torch.isfinite(kkt).flatten(1).all(1)
    kkt = torch.where(finite[:, None, None], kkt, torch.eye(2 * n + m, dtype=Az.dtype))
    sol, info = torch.linalg.solve_ex(kkt, rhs)
    singular = (info != 0).nonzero().flatten()  # (a PSD cost can leave it singular: least squares)
    if singular.numel():
        sol[singular] = torch.linalg.lstsq(kkt[singular], rhs[singular], driver="gelsd").solution
    miss = torch.linalg.matrix_norm(kkt @ sol - rhs)
    consistent = finite & (miss <= KKT_RTOL * torch.linalg.matrix_norm(rhs).clamp_min(1.0))
    return sol[:, :n], sol[:, n:n + m], sol[:, n + m:], consistent


def held(A: Tensor, B: Tensor, atol: float) -> list[int]:
    """Coordinates i whose rows of A (b, N, N) and B (b, N, m) are [e_i, 0] on every trajectory
    of the batch (b ≥ 1)."""
    N = A.shape[-1]
    eye = torch.eye(N, dtype=A.dtype)
    row_a = (A - eye).abs().amax(0)  # (N, N): the largest departure over the batch
    row_b = B.abs().amax(0)
    return [i for i in range(N) if float(row_a[i].max()) <= atol and float(row_b[i].max()) <= atol]
