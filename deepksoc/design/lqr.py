"""Infinite-horizon LQR with every gain checked before it is returned.

**The constant coordinate.** Ψ = [η, ..., 1] has a mode with eigenvalue exactly 1
that no input moves, so the Riccati equation on the full Ψ has no stabilising
solution (the symplectic pencil has eigenvalues on the unit circle). deepksoc
uses the *affine* formulation: write Ψ = [z; 1], so z⁺ = A_z z + a + B_z u with
the drift a = A[z, c]. For the average cost the optimal policy is

    u = ū − K (z − z̄),    K = LQR gain of (A_z, B_z, Q_z, R),

where (z̄, ū) is the cheapest equilibrium,
    min z̄ᵀQ_z z̄ + 2 q_cᵀ z̄ + ūᵀRū  s.t.  z̄ = A_z z̄ + a + B_z ū,
solved through its KKT system. In Ψ coordinates u = −K_Ψ Ψ with
K_Ψ = [K, −(ū + K z̄)]: the constant column carries the offset that steers the
lifted state to the best operating point; the other columns are the plain LQR
gain, unchanged by the constant. (Alternatively ``discount=γ < 1`` solves the
Riccati equation for (√γ A, √γ B) on all of Ψ; it also shrinks the gain on the
other modes and is offered for comparison.)

Checks, in order, each a function below: stabilisability of (A_z, B_z) and
detectability of (A_z, Q_z^{1/2}) by the PBH rank test on every mode with |λ| ≥ 1;
the sizes of K and P against ``max_gain`` / ``max_riccati`` (an enormous gain means
the problem is numerically ill-posed); the Riccati residual; P positive
semi-definite; the closed-loop spectral radius of A_z − B_z K below 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg
import torch
from torch import Tensor

from deepksoc import checks
from deepksoc.errors import (
    ConfigError,
    DesignError,
    ShapeError,
    UndetectableError,
    UnstabilisableError,
)

RICCATI_RTOL = 1e-8
# A gain or Riccati solution this large means the lifted problem is ill-posed (a mode
# that is barely controllable, a barely detectable cost): refuse rather than return it.
MAX_GAIN = 1e6
MAX_RICCATI = 1e10
PBH_RTOL = 1e-9
# A row of [A B] this close to [e_i, 0] is a held coordinate (split off like the constant).
HELD_ATOL = 1e-9
POLISH_ITERATIONS = 100


@dataclass
class LQRResult:
    """K (m, N) with u = −K Ψ; P the Riccati solution on the non-constant coordinates."""

    K: Tensor
    P: Tensor
    report: dict[str, Any] = field(default_factory=dict)


class Problem(NamedTuple):
    """The Riccati problem actually solved, on the kept coordinates ``keep`` of Ψ."""

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    keep: list[int]
    drift: np.ndarray | None  # A[keep, split] (affine split), else None
    q_c: np.ndarray | None  # Q[keep, split]
    method: str
    split: list[int]  # the constant coordinate (first, if any) and the held ones


def lqr(A, B, Q, R, *, constant_index: int | None = None, discount: float | None = None,
        max_gain: float = MAX_GAIN, max_riccati: float = MAX_RICCATI) -> LQRResult:
    """Infinite-horizon LQR for Ψ⁺ = AΨ + Bu, cost ΨᵀQΨ + uᵀRu; u = −KΨ.

    Args:
        A (N, N), B (N, m), Q (N, N) symmetric PSD, R (m, m) symmetric PD.
        constant_index: coordinate of Ψ that is identically 1 (its row of A must be
            e_c and of B zero); handled by the affine formulation (module docstring).
        discount: γ in (0, 1]: solve the discounted problem instead (no affine split).
        max_gain, max_riccati: refuse ‖K‖ or ‖P‖ (max abs entry) beyond these.
    Returns:
        :class:`LQRResult` with K (m, N) and a report of every check.
    Raises:
        UnstabilisableError / UndetectableError naming the offending eigenvalue;
        DesignError for a failed or untrustworthy solve; ShapeError / CovarianceError
        for bad matrices.
    """
    A, B, Q, R = validated(A, B, Q, R, discount)
    report: dict[str, Any] = {"lifted_dim": A.shape[0], "input_dim": B.shape[1]}
    problem = split_constant(A, B, Q, constant_index, discount)
    report["method"] = problem.method
    if not problem.keep:
        raise UnstabilisableError(
            f"no coordinate is left for the input to move: every one keeps its value whatever "
            f"the input (rows [e_i, 0] of [A B]: {problem.split}); the input has no authority "
            f"here", eigenvalue=1.0)
    check_stabilisable(problem.A, problem.B)
    check_detectable(problem.A, problem.Q)
    P, K = solve_riccati(problem.A, problem.B, problem.Q, R)
    check_size(K, P, max_gain, max_riccati, report)
    check_residual(problem.A, problem.B, problem.Q, P, K, report)
    check_psd(P)
    check_closed_loop(A, B, problem.keep, K, constant_index, discount, report)
    report["held_coordinates"] = [i for i in problem.split if i != constant_index]
    return LQRResult(K=torch.from_numpy(assemble_gain(A, B, Q, R, problem, K, constant_index,
                                                      report)),
                     P=torch.from_numpy(P), report=report)


def validated(A, B, Q, R, discount):
    """The four matrices as float64 numpy arrays, checked for shape, finiteness and definiteness."""
    A, B, Q, R = _np("A", A), _np("B", B), _np("Q", Q), _np("R", R)
    N = A.shape[0]
    if A.ndim != 2 or A.shape != (N, N):
        raise ShapeError(f"A: expected a square matrix, got shape {A.shape}")
    if B.ndim != 2 or B.shape[0] != N:
        raise ShapeError(f"B: expected shape ({N}, m), got {B.shape}")
    m = B.shape[1]
    if Q.shape != (N, N):
        raise ShapeError(f"Q: expected shape ({N}, {N}), got {Q.shape}")
    if R.shape != (m, m):
        raise ShapeError(f"R: expected shape ({m}, {m}), got {R.shape}")
    checks.psd_matrix("Q", torch.from_numpy(Q), atol=1e-10)
    checks.spd_matrix("R", torch.from_numpy(R))
    if discount is not None and not (0 < discount <= 1):
        raise ConfigError(f"discount must be in (0, 1], got {discount}")
    return A, B, Q, R


def split_constant(A, B, Q, c: int | None, discount: float | None) -> Problem:
    """The affine split off the constant coordinate ``c`` and every held coordinate, or the
    (discounted) whole problem."""
    N = A.shape[0]
    if c is not None and not (0 <= c < N):
        raise ShapeError(f"constant_index {c} outside 0..{N - 1}")
    if c is not None and discount is None and not _held(A, B, c, atol=1e-12):
        raise DesignError(
            f"coordinate {c} is declared constant but its row of [A B] is not [e_{c}, 0]"
        )
    if discount is None:
        held = held_coordinates(A, B, exclude=c)
        split = ([] if c is None else [c]) + held
        if split:
            keep = [i for i in range(N) if i not in split]
            what = " and ".join((["constant coordinate"] if c is not None else [])
                                + ([f"held coordinates {held}"] if held else []))
            return Problem(A[np.ix_(keep, keep)], B[keep], Q[np.ix_(keep, keep)], keep,
                           A[np.ix_(keep, split)], Q[np.ix_(keep, split)],
                           f"affine ({what} split off)", split)
    g = 1.0 if discount is None else float(discount)
    return Problem(np.sqrt(g) * A, np.sqrt(g) * B, Q, list(range(N)), None, None,
                   "standard" if discount is None else f"discounted (γ = {discount})", [])


def held_coordinates(A, B, exclude: int | None = None, atol: float = HELD_ATOL) -> list[int]:
    """Coordinates i whose row of [A B] is [e_i, 0]: they keep their value whatever the input
    (the prior-gain estimate b̂ of the unknown-gain plant in CE mode). Such a mode has
    eigenvalue 1 and no input reaches it, so the Riccati equation on all of Ψ has no
    stabilising solution; like the constant, each is split off and handled by the affine
    formulation, its value an offset the gain answers linearly."""
    return [i for i in range(A.shape[0]) if i != exclude and _held(A, B, i, atol)]


def _held(A, B, i: int, atol: float) -> bool:
    e = np.zeros(A.shape[0])
    e[i] = 1.0
    return bool(np.allclose(A[i], e, rtol=0, atol=atol) and np.allclose(B[i], 0.0, rtol=0, atol=atol))


def check_stabilisable(A, B) -> None:
    bad = _pbh(A, B, "input")
    if bad is not None:
        raise UnstabilisableError(
            f"(A, B) is not stabilisable: the mode λ = {_fmt(bad[0])} cannot be reached by "
            f"the input (PBH rank test, smallest singular value {bad[1]:.3g})",
            eigenvalue=bad[0],
        )


def check_detectable(A, Q) -> None:
    bad = _pbh(A, _psd_sqrt(Q), "output")
    if bad is not None:
        raise UndetectableError(
            f"(A, Q^1/2) is not detectable: the mode λ = {_fmt(bad[0])} is not stable and "
            f"the cost never sees it (PBH rank test, smallest singular value {bad[1]:.3g}); "
            f"weight it in Q or make it stable",
            eigenvalue=bad[0],
        )


def solve_riccati(A, B, Q, R) -> tuple[np.ndarray, np.ndarray]:
    """(P, K) of the discrete algebraic Riccati equation, P symmetrised.

    scipy's Schur-method solution is polished by fixed-point iterations of the Riccati map
    (contractive at the stabilising solution) when its residual is above the tolerance: a
    coordinate the data keep at zero (entries of 1e-30 in A) leaves the pencil badly scaled and
    the direct solution a few digits short.
    """
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"the discrete Riccati equation has no stabilising solution: {exc}") from exc
    P = 0.5 * (P + P.T)
    K = _gain(A, B, R, P)
    best = (_residual(A, B, Q, P, K), P, K)
    for _ in range(POLISH_ITERATIONS):
        if not best[0] > 0.01 * RICCATI_RTOL:
            break
        P = Q + A.T @ P @ A - A.T @ P @ B @ K
        P = 0.5 * (P + P.T)
        K = _gain(A, B, R, P)
        res = _residual(A, B, Q, P, K)
        if not res < best[0]:
            break
        best = (res, P, K)
    return best[1], best[2]


def _gain(A, B, R, P):
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def _residual(A, B, Q, P, K) -> float:
    residual = A.T @ P @ A - P - A.T @ P @ B @ K + Q
    return float(np.linalg.norm(residual) / max(1.0, np.linalg.norm(P)))


def check_size(K, P, max_gain: float, max_riccati: float, report: dict) -> None:
    # Size before the residual: an ill-posed problem also has an inaccurate residual, and
    # "absurd" is the diagnosis.
    report["gain_max_abs"] = float(np.abs(K).max())
    report["riccati_max_abs"] = float(np.abs(P).max())
    if report["gain_max_abs"] > max_gain or report["riccati_max_abs"] > max_riccati:
        raise DesignError(
            f"refusing an absurd design: max |K| = {report['gain_max_abs']:.3g} "
            f"(limit {max_gain:g}), max |P| = {report['riccati_max_abs']:.3g} (limit "
            f"{max_riccati:g}); the lifted model is close to unstabilisable or the cost "
            f"close to undetectable"
        )


def check_residual(A, B, Q, P, K, report: dict) -> None:
    rel = _residual(A, B, Q, P, K)
    report["riccati_residual"] = rel
    if not np.isfinite(rel) or rel > RICCATI_RTOL:
        raise DesignError(f"Riccati residual {rel:.3g} exceeds {RICCATI_RTOL:g}: the solve is inaccurate")


def check_psd(P) -> None:
    p_min = float(np.linalg.eigvalsh(P).min())
    if p_min < -1e-9 * max(1.0, np.abs(P).max()):
        raise DesignError(f"Riccati solution is not positive semi-definite (eigenvalue {p_min:.3g})")


def check_closed_loop(A, B, keep, K, c, discount, report: dict) -> None:
    """The gain is judged on the true (undiscounted) closed loop of the kept coordinates."""
    eig_cl = np.linalg.eigvals(A[np.ix_(keep, keep)] - B[keep] @ K)
    if discount is not None and c is not None:
        # the constant keeps eigenvalue 1 in the true closed loop: judge the other modes
        eig_cl = np.delete(eig_cl, np.argmin(np.abs(eig_cl - 1.0)))
    rho = float(np.abs(eig_cl).max()) if eig_cl.size else 0.0
    report["spectral_radius"] = rho
    report["closed_loop_abs_eigs"] = sorted(np.abs(eig_cl).round(6).tolist(), reverse=True)
    if not rho < 1.0:
        worst = complex(eig_cl[np.argmax(np.abs(eig_cl))])
        raise DesignError(f"the closed loop A − BK is unstable: eigenvalue {_fmt(worst)}")


def assemble_gain(A, B, Q, R, problem: Problem, K, c, report: dict) -> np.ndarray:
    """K_Ψ (m, N): K on the kept coordinates and, after an affine split, one offset column per
    split coordinate: the cheapest equilibrium is linear in their values (z̄ = Z e, ū = U e),
    so u = ū − K(z − z̄) gives the column −(U + K Z)."""
    K_full = np.zeros((B.shape[1], A.shape[0]))
    K_full[:, problem.keep] = K
    if problem.drift is not None:
        Z, U = cheapest_equilibrium(problem.A, problem.B, problem.drift, problem.Q,
                                    problem.q_c, R)
        K_full[:, problem.split] = -(U + K @ Z)
        if c is not None:  # the constant is the first split coordinate, its value 1
            z_bar, u_bar = Z[:, 0], U[:, 0]
            report["equilibrium_u"] = u_bar.tolist()
            report["equilibrium_cost"] = float(
                z_bar @ problem.Q @ z_bar + 2 * problem.q_c[:, 0] @ z_bar + Q[c, c]
                + u_bar @ R @ u_bar)
    return K_full


def value_matrix(A, B, Q, R, P, *, constant_index: int | None = None,
                 discount: float | None = None) -> Tensor:
    """M (N, N) with Ψᵀ M Ψ the value the design's Riccati solution P assigns to Ψ: P itself
    for the whole (discounted) problem; after the affine split, the relative value of the
    deviation from the cheapest equilibrium of the split coordinates e, (z − Z e)ᵀ P (z − Z e)."""
    A, B, Q, R = validated(A, B, Q, R, discount)
    problem = split_constant(A, B, Q, constant_index, discount)
    P = np.asarray(P, dtype=np.float64)
    N = A.shape[0]
    T = np.zeros((len(problem.keep), N))
    T[:, problem.keep] = np.eye(len(problem.keep))
    if problem.drift is not None:
        Z, _ = cheapest_equilibrium(problem.A, problem.B, problem.drift, problem.Q,
                                    problem.q_c, R)
        T[:, problem.split] = -Z
    return torch.from_numpy(T.T @ P @ T)


def cheapest_equilibrium(Az, Bz, drift, Qz, q_c, R):
    """argmin z̄ᵀQz̄ + 2qᵀz̄ + ūᵀRū s.t. (I − A) z̄ − B ū = a, via the KKT system; a, q may be
    matrices (one column per split coordinate), giving one (z̄, ū) column each."""
    n, m = Bz.shape
    kkt = np.zeros((2 * n + m, 2 * n + m))
    kkt[:n, :n] = 2 * Qz
    kkt[n : n + m, n : n + m] = 2 * R
    con = np.hstack([np.eye(n) - Az, -Bz])
    kkt[n + m :, : n + m] = con
    kkt[: n + m, n + m :] = con.T
    q_c, drift = q_c.reshape(n, -1), drift.reshape(n, -1)
    rhs = np.concatenate([-2 * q_c, np.zeros((m, q_c.shape[1])), drift])
    sol, *_ = np.linalg.lstsq(kkt, rhs, rcond=None)
    if np.linalg.norm(kkt @ sol - rhs) > 1e-8 * max(1.0, np.linalg.norm(rhs)):
        raise DesignError("the lifted model has no equilibrium the input can hold (KKT system inconsistent)")
    return sol[:n], sol[n : n + m]


def _np(name: str, x) -> np.ndarray:
    t = x if isinstance(x, Tensor) else torch.as_tensor(np.asarray(x, dtype=np.float64))
    t = t.detach().to(torch.float64)
    checks.finite(name, t)
    return t.cpu().numpy()


def _pbh(A: np.ndarray, M: np.ndarray, side: str) -> tuple[complex, float] | None:
    """First eigenvalue with |λ| ≥ 1 failing the PBH rank test, or None.

    side 'input': rank [A − λI, B] = n (stabilisability); 'output': rank [A − λI; C] = n.
    """
    n = A.shape[0]
    scale = max(1.0, np.abs(A).max(), np.abs(M).max() if M.size else 0.0)
    for lam in np.linalg.eigvals(A):
        if abs(lam) < 1.0 - 1e-12:
            continue
        shifted = A - lam * np.eye(n)
        test = np.hstack([shifted, M]) if side == "input" else np.vstack([shifted, M])
        sv = np.linalg.svd(test, compute_uv=False)
        if sv[n - 1] <= PBH_RTOL * scale * max(test.shape):
            return complex(lam), float(sv[n - 1])
    return None


def _fmt(lam: complex) -> str:
    return f"{lam.real:.6g}{lam.imag:+.6g}j (|λ| = {abs(lam):.6g})"


def _psd_sqrt(Q: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (Q + Q.T))
    return (V * np.sqrt(np.clip(w, 0, None))).T
