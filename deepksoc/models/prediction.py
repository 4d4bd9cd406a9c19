"""Multi-step prediction with a lifted model, and its error: one definition for the training
loss, the model comparison and the prediction floor.

The latent is rolled forward from Ψ(η_0) with A and B (and a bilinear model's N) only (no
re-encoding), which is what the LQR design assumes; η is read back through C = [I 0].
"""

from __future__ import annotations

import torch
from torch import Tensor


def rolled_latent(model, eta0: Tensor, u: Tensor, psi0: Tensor | None = None) -> Tensor:
    """Ψ_1..Ψ_H rolled from Ψ(η_0): eta0 (B, d), u (B, H, m) -> (B, H, N); ``psi0``: Ψ(η_0)
    when the caller has encoded it already."""
    psi = model.encode(eta0) if psi0 is None else psi0
    # A, B and N assembled once (a deep model builds them from its blocks on each read: in
    # the loop that was H assemblies, and H of their backward passes); every step's input term
    # in one product; unbind (not indexing) so that the backward pass stacks the H gradients
    # once instead of scattering each into a zero tensor
    A_t = model.A.T
    drive = (u @ model.B.T).unbind(1)
    rolled = []
    if model.N is not None:  # bilinear: the input's effect depends on the state it meets
        m, n = model.N.shape[:2]
        # Σ_j u_j N_j Ψ as one product with the stacked N_j and a weighted sum over j (the
        # einsum of the three made a (B, n, n) tensor each step)
        N_t = model.N.reshape(m * n, n).T
        for drive_k, u_k in zip(drive, u.unbind(1)):
            moved = ((psi @ N_t).unflatten(-1, (m, n)) * u_k[..., None]).sum(-2)
            psi = psi @ A_t + drive_k + moved
            rolled.append(psi)
        return torch.stack(rolled, 1)
    for drive_k in drive:
        psi = psi @ A_t + drive_k
        rolled.append(psi)
    return torch.stack(rolled, 1)


def per_step_error(model, eta: Tensor, u: Tensor, std: Tensor, rolled: Tensor | None = None) -> Tensor:
    """Mean squared error of the normalised η at steps 1..H, η rolled from η_0 alone: (H,).

    Args:
        eta: (B, H+1, d) the true trajectory; u: (B, H, m) its inputs.
        std: (d,) the normalisation of η (the training set's std).
        rolled: the latent of :func:`rolled_latent`, when the caller already has it.
    """
    if rolled is None:
        rolled = rolled_latent(model, eta[:, 0], u)
    d = model.eta_dim
    return (((rolled[..., :d] - eta[:, 1:]) / std) ** 2).mean((0, 2))


def rms_error(model, eta: Tensor, u: Tensor, std: Tensor, horizon: int) -> float:
    """Normalised RMS error of η over steps 1..horizon (the comparison's number)."""
    with torch.no_grad():
        e = per_step_error(model, eta[:, : horizon + 1], u[:, :horizon], std)
    return float(e.mean().sqrt())


HORIZONS = (10, 30, 50)


def error_rows(first, second, eta: Tensor, u: Tensor, std: Tensor,
               horizons=HORIZONS) -> list[tuple[int, float, float]]:
    """(H, first's error, second's error) by :func:`rms_error` at each horizon H."""
    return [(H, rms_error(first, eta, u, std, H), rms_error(second, eta, u, std, H))
            for H in horizons]


def error_table(rows: dict[str, list[tuple[int, float, float]]], *, key: str,
                names: tuple[str, str] = ("DMD", "deep")) -> str:
    """Markdown of :func:`error_rows` by label (the ``key`` column): both errors and their ratio."""
    a, b = names
    lines = [f"| {key} | H | {a} | {b} | {b} / {a} |", "|---|---:|---:|---:|---:|"]
    for label, label_rows in rows.items():
        lines += [f"| {label} | {H} | {ea:.4f} | {eb:.4f} | {eb / ea:.2f} |"
                  for H, ea, eb in label_rows]
    return "\n".join(lines)
