"""How close can any lifted linear model Ψ⁺ = AΨ + Bu come to CE data? A regression floor.

A lifted model predicts η_k = C A^k Ψ(η_0) + Σ_{j<k} C A^{k-1-j} B u_j: a function of η_0
plus a response *linear in the inputs* that does not depend on the state. For every step k,
:func:`floor` fits by least squares the larger class

    η_k ≈ W_k Φ(η_0) + Σ_{j<k} M_{k,j} u_j,

with W_k and M_{k,j} free for every k (no A^k structure, any time-varying input response).
With Φ(η_0) = [1, monomials of the normalised η_0 (:func:`monomials`), Ψ(η_0) of the models
compared], the class contains each of those models exactly, so its held-out error estimates
the best error a lifted linear model with such features can reach. ``state_dependent`` adds
the products u_j · [1, η_0] (an input response that depends on the state, as a bilinear model
Ψ⁺ = AΨ + (B + Σ N_i Ψ_i)u would have) to show what the constant B costs.
"""

from __future__ import annotations

import torch
from torch import Tensor


def monomials(z: Tensor, degree: int) -> list[Tensor]:
    """Every product of the columns of z (B, d) of degree 1..``degree``, each once: (B, 1) columns."""
    d = z.shape[1]
    cols, prev = [], [(i,) for i in range(d)]
    for _ in range(degree):
        cols += [z[:, list(idx)].prod(1, keepdim=True) for idx in prev]
        prev = [idx + (j,) for idx in prev for j in range(idx[-1], d)]
    return cols


def ridge_fit(X: Tensor, Y: Tensor, lam: float):
    """Least squares Y ≈ X W + b on standardised X with ridge ``lam``; returns the predictor."""
    mu, sd = X.mean(0), X.std(0)
    keep = sd > 1e-10  # constant columns carry nothing once the intercept is fitted
    Xs = (X[:, keep] - mu[keep]) / sd[keep]
    ym = Y.mean(0)
    eye = torch.eye(Xs.shape[1], dtype=X.dtype)
    W = torch.linalg.solve(Xs.T @ Xs + lam * len(X) * eye, Xs.T @ (Y - ym))
    return lambda Z: ((Z[:, keep] - mu[keep]) / sd[keep]) @ W + ym


def floor(fit: tuple, held: tuple, H: int, mean: Tensor, std: Tensor, ridge: float = 1e-6,
          state_dependent: bool = False) -> Tensor:
    """Per-step held-out mean squared error (normalised η, mean over coordinates) of the
    least-squares predictor η_k ≈ W_k Φ(η_0) + Σ_j M_{k,j} u_j, k = 1..H: (H,).

    ``fit`` and ``held`` are (Φ(η_0) (B, F), η (B, ≥H+1, d), u (B, ≥H, m)); with
    ``state_dependent`` the products u_j · [1, normalised η_0] join the regressors."""

    def regressors(phi, eta, u, k):
        parts = [phi, u[:, :k].flatten(1)]
        if state_dependent:
            z = torch.cat([torch.ones_like(eta[:, 0, :1]), (eta[:, 0] - mean) / std], 1)
            parts.append((u[:, :k, :, None] * z[:, None, None, :]).flatten(1))
        return torch.cat(parts, 1)

    out = []
    for k in range(1, H + 1):
        predict = ridge_fit(regressors(*fit, k), (fit[1][:, k] - mean) / std, ridge)
        err = predict(regressors(*held, k)) - (held[1][:, k] - mean) / std
        out.append((err**2).mean())
    return torch.stack(out)


def features(eta0: Tensor, mean: Tensor, std: Tensor, lifted_models=(), degree: int = 3) -> Tensor:
    """Φ(η_0) = [1, monomials of the normalised η_0 up to ``degree``, Ψ(η_0) of each model]."""
    z = (eta0 - mean) / std
    with torch.no_grad():
        learned = [m.encode(eta0) for m in lifted_models]
    return torch.cat([torch.ones_like(z[:, :1]), *monomials(z, degree), *learned], 1)
