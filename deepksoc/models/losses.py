"""Training losses of the deep Koopman model (each logged on its own, weighted from config).

* ``prediction``: multi-step prediction of η over a horizon H. The latent is rolled
  forward from Ψ(η_0) with A and B only, η read through C = [I 0]; the error of step k
  is normalised by the training std of η and weighted by γ^k (weights sum to 1).
* ``latent``: the rolled latent against Ψ(η_k) of the data, on the learned coordinates
  φ (the η block is already the prediction loss), same weights.
* ``stabilisability``: with K from ``iters`` differentiable Riccati iterations on the
  non-constant block (A_z, B_z) with Q = I, R = I,

      L_stab = relu(ρ(A_z − B_z K) − (1 − δ))²,

  ρ the spectral radius. It is exactly zero when that K places every mode but the
  constant strictly inside the circle of radius 1 − δ, and positive with a gradient
  that pushes the offending eigenvalues in otherwise.

  Why Q = I, R = I and not the design's 𝒬 and R: the loss asks whether *some* gain
  stabilises (A_z, B_z) with margin, which an LQR gain with Q ≻ 0 answers for any R ≻ 0;
  the design's 𝒬 is only semi-definite (zero on φ), so its gain leaves unseen modes alone and
  would not test them. Whether the design's cost sees every unstable mode (detectability) is
  the design step's own check. A finite number of iterations from P = Q under-converges on
  barely stabilisable pairs, which makes the loss conservative (positive a little early),
  never blind (tests/test_deep.py).
"""

from __future__ import annotations

import torch
from torch import Tensor

from deepksoc.models import prediction


def step_weights(horizon: int, discount: float, dtype=torch.float64) -> Tensor:
    w = discount ** torch.arange(1, horizon + 1, dtype=dtype)
    return w / w.sum()


def rollout_losses(model, eta: Tensor, u: Tensor, weights: Tensor) -> dict[str, Tensor]:
    """eta (B, H+1, d), u (B, H, m) -> {'prediction', 'latent', 'per_step' (H,)}."""
    n_lat = model.latent_dim
    rolled = prediction.rolled_latent(model, eta[:, 0], u)  # (B, H, N)
    per_step = prediction.per_step_error(model, eta, u, model.eta_std, rolled=rolled)
    # The target φ(η_k) is not detached: the encoder is trained to be predictable by A, B
    # (the Koopman consistency), as well as A, B to predict it; the prediction loss on η,
    # which φ cannot lower by collapsing, keeps the features informative.
    target = model.features(eta[:, 1:]) if n_lat else None  # (B, H, latent)
    return _weighted(model, rolled, per_step, target, weights)


def _weighted(model, rolled: Tensor, per_step: Tensor, target: Tensor | None,
              weights: Tensor) -> dict[str, Tensor]:
    """The weighted losses of windows rolled to ``rolled`` (B, H, N) with per-step η errors
    ``per_step`` (H,), the latent one against ``target`` φ(η_1..η_H) (B, H, latent; None
    without features)."""
    d, n_lat = model.eta_dim, model.latent_dim
    if target is not None:
        latent = ((rolled[..., d : d + n_lat] - target) ** 2).mean((0, 2))
    else:
        latent = per_step.new_zeros(per_step.shape)
    return {
        "prediction": (weights * per_step).sum(),
        "latent": (weights * latent).sum(),
        "per_step": per_step.detach(),
    }


def trajectory_losses(model, eta: Tensor, u: Tensor, starts: Tensor,
                      weights: Tensor) -> dict[str, Tensor]:
    """:func:`rollout_losses` of every window of H + 1 steps starting at ``starts`` in whole
    trajectories eta (K, T+1, d), u (K, T, m), each state encoded once: the windows of a
    trajectory overlap (every state lies in about H / stride of them), and encoding each
    window's states on their own repeats φ as many times."""
    H = weights.shape[0]
    K, W = eta.shape[0], starts.shape[0]
    steps = starts[:, None] + torch.arange(H + 1, device=starts.device)  # (W, H+1)
    eta_w = eta[:, steps].reshape(K * W, H + 1, -1)
    u_w = u[:, steps[:, :-1]].reshape(K * W, H, -1)
    features = model.features(eta)  # (K, T+1, latent)
    psi0 = [eta[:, starts], features[:, starts]]
    if model.constant:
        psi0.append(torch.ones_like(eta[:, starts, :1]))
    rolled = prediction.rolled_latent(model, None, u_w, psi0=torch.cat(psi0, -1).reshape(K * W, -1))
    per_step = prediction.per_step_error(model, eta_w, u_w, model.eta_std, rolled=rolled)
    n_lat = model.latent_dim
    target = features[:, steps[:, 1:]].reshape(K * W, H, n_lat) if n_lat else None
    return _weighted(model, rolled, per_step, target, weights)


def riccati_gain(A: Tensor, B: Tensor, iters: int) -> Tensor:
    """K after ``iters`` value iterations of the DARE with Q = I, R = I (differentiable)."""
    n, m = B.shape
    Q = torch.eye(n, dtype=A.dtype, device=A.device)
    R = torch.eye(m, dtype=A.dtype, device=A.device)
    P = Q
    for _ in range(iters):
        S = R + B.T @ P @ B
        P = Q + A.T @ P @ A - A.T @ P @ B @ torch.linalg.solve(S, B.T @ P @ A)
        P = 0.5 * (P + P.T)
    return torch.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def stabilisability_loss(model, margin: float = 0.01, iters: int = 30) -> Tensor:
    """relu(ρ(A_z − B_z K) − (1 − δ))² on the non-constant block; see module docstring. A
    bilinear model is asked at u = 0 and its frozen point Ψ̄, the pair (A, B(Ψ̄)) its stationary
    read-out designs on and its scheduled ones meet at the data's centre."""
    A = model.A
    B = model.B if model.N is None else model.input_matrix(model.frozen_point)
    c = model.constant_index
    if c is not None:
        keep = [i for i in range(A.shape[0]) if i != c]
        A, B = A[keep][:, keep], B[keep]
    with torch.no_grad():  # the usual case, a pair stabilisable with margin, costs no backward
        K = riccati_gain(A, B, iters)
        if float(torch.linalg.eigvals(A - B @ K).abs().max()) < 1.0 - margin:
            return A.new_zeros(())  # exactly zero, and so is its gradient
    K = riccati_gain(A, B, iters)
    rho = torch.linalg.eigvals(A - B @ K).abs().max()
    return torch.relu(rho - (1.0 - margin)) ** 2
