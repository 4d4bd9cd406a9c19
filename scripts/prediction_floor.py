"""How close can any lifted linear model Ψ⁺ = AΨ + Bu come to the CE data? A regression floor.

    python scripts/prediction_floor.py --data data/paper_many_N2000_T100_seed0.npz \\
        --ckpt outputs/train/exp15/checkpoints/best.ckpt [more checkpoints ...]

A lifted model predicts η_k = C A^k Ψ(η_0) + Σ_{j<k} C A^{k-1-j} B u_j: a function of η_0
plus a response *linear in the inputs* that does not depend on the state. For every step k
this script fits, by least squares on fresh CE trajectories of the training recipe (seed
100), the larger class

    η_k ≈ W_k Φ(η_0) + Σ_{j<k} M_{k,j} u_j,

with W_k and M_{k,j} free for every k (no A^k structure, any time-varying input response)
and Φ(η_0) = [1, monomials of the normalised η_0 up to degree 3, Ψ(η_0) of every checkpoint
given]. The class contains each given deep model (and DMD) exactly, so its held-out error
(the seed-1 trajectories compare_models.py uses) estimates the best error a lifted linear
model with such features can reach: a floor for the deep/DMD ratio. A second fit adds the
products u_j · [1, η_0] (an input response that depends on the state, as a bilinear model
Ψ⁺ = AΨ + (B + Σ N_i Ψ_i)u would have) to show what the constant B costs.
"""

from __future__ import annotations

import argparse

import compare_models
import torch

from deepksoc import data as datasets
from deepksoc import models, systems


def monomials(z: torch.Tensor, degree: int) -> list[torch.Tensor]:
    d = z.shape[1]
    cols, prev = [], [(i,) for i in range(d)]
    for _ in range(degree):
        cols += [z[:, list(idx)].prod(1, keepdim=True) for idx in prev]
        prev = [idx + (j,) for idx in prev for j in range(idx[-1], d)]
    return cols


def ridge_fit(X: torch.Tensor, Y: torch.Tensor, lam: float):
    mu, sd = X.mean(0), X.std(0)
    keep = sd > 1e-10  # constant columns carry nothing once the intercept is fitted
    Xs = (X[:, keep] - mu[keep]) / sd[keep]
    ym = Y.mean(0)
    eye = torch.eye(Xs.shape[1], dtype=X.dtype)
    W = torch.linalg.solve(Xs.T @ Xs + lam * len(X) * eye, Xs.T @ (Y - ym))
    return lambda Z: ((Z[:, keep] - mu[keep]) / sd[keep]) @ W + ym


def floor(fit: tuple, held: tuple, H: int, mean, std, ridge: float = 1e-6,
          state_dependent: bool = False) -> torch.Tensor:
    """Per-step held-out mean squared error (normalised η, mean over coordinates) of the
    least-squares predictor η_k ≈ W_k Φ(η_0) + Σ_j M_{k,j} u_j, k = 1..H.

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--ckpt", nargs="+", required=True)
    ap.add_argument("--fit-traj", type=int, default=20_000)
    ap.add_argument("--heldout", type=int, default=2000)
    ap.add_argument("--ridge", type=float, default=1e-6)
    args = ap.parse_args()
    system = systems.make("paper")
    ds = datasets.load(args.data)
    dmd = models.fit_dmd(ds.eta, ds.u)
    deeps = [compare_models.load_deep(c) for c in args.ckpt]
    mean, std = deeps[0].eta_mean, deeps[0].eta_std
    H = 50
    eta_h, u_h = compare_models.heldout(ds.meta, args.heldout, H + 10, system)
    fit_meta = {**ds.meta, "data": {**ds.meta["data"], "seed": 99}}  # heldout() adds 1: seed 100
    eta_f, u_f = compare_models.heldout(fit_meta, args.fit_traj, H + 10, system)

    def features(eta0):
        z = (eta0 - mean) / std
        with torch.no_grad():
            learned = [m.encode(eta0) for m in deeps]
        return torch.cat([torch.ones_like(z[:, :1]), *monomials(z, 3), *learned], 1)

    fit, held = (features(eta_f[:, 0]), eta_f, u_f), (features(eta_h[:, 0]), eta_h, u_h)
    per_step = {name: floor(fit, held, H, mean, std, args.ridge, state_dependent=dep)
                for name, dep in (("linear in u", False), ("state-dependent input", True))}

    def model_steps(m):
        return compare_models.per_step_error(m, eta_h, u_h, std, H)

    rows = {"DMD": model_steps(dmd)}
    rows.update({f"deep {c}": model_steps(m) for c, m in zip(args.ckpt, deeps, strict=True)})
    rows.update({f"floor, {n}": v for n, v in per_step.items()})
    print(f"training data {args.data}; floor fitted on {args.fit_traj} fresh trajectories, "
          f"{held[0].shape[1]} features of η_0; {args.heldout} held-out "
          f"trajectories\n")
    print("normalised RMS error over steps 1..H (ratio to DMD)\n")
    print("| predictor | H = 10 | H = 30 | H = 50 |\n|---|---:|---:|---:|")
    dmd_rms = {h: float(rows["DMD"][:h].mean().sqrt()) for h in (10, 30, 50)}
    for name, e in rows.items():
        cells = [f"{float(e[:h].mean().sqrt()):.4f} ({float(e[:h].mean().sqrt()) / dmd_rms[h]:.3f})"
                 for h in (10, 30, 50)]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
