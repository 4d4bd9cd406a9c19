"""How close can any lifted linear model Ψ⁺ = AΨ + Bu come to the CE data? A regression floor
(:mod:`deepksoc.models.floor`), beside DMD and the given deep models, on held-out trajectories.

    python scripts/prediction_floor.py --data data/paper_many_N2000_T100_seed0.npz \\
        --ckpt outputs/train/exp15/checkpoints/best.ckpt [more checkpoints ...]

The floor is fitted on ``--fit-traj`` fresh trajectories of the training data's recipe (seed
+ 100) and measured on the held-out set of ``compare_models.py`` (seed + 1).
"""

from __future__ import annotations

import argparse

from deepksoc import config, models, systems
from deepksoc import data as datasets
from deepksoc.models import floor
from deepksoc.models.prediction import per_step_error

H = 50


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="the deep models' training dataset (required)")
    ap.add_argument("--ckpt", nargs="+", required=True, help="deep checkpoints (required)")
    ap.add_argument("--fit-traj", type=int, default=20_000,
                    help="trajectories the floor is fitted on (20000)")
    ap.add_argument("--heldout", type=int, default=2000, help="held-out trajectories (2000)")
    ap.add_argument("--ridge", type=float, default=1e-6, help="the floor's ridge (1e-6)")
    args = ap.parse_args()
    ds = datasets.load(args.data)
    system = systems.build(ds.meta["system"]["name"])
    systems.check_recorded(ds.meta["system"], system, f"dataset {args.data}", allow=False)
    dmd = config.build("model/dmd")(ds.eta, ds.u)
    deeps = [models.load_deep(c) for c in args.ckpt]
    mean, std = deeps[0].eta_mean, deeps[0].eta_std
    held = datasets.regenerate(ds.meta, system, n_traj=args.heldout, horizon=H + 10)
    fitted = datasets.regenerate(ds.meta, system, n_traj=args.fit_traj, horizon=H + 10,
                                 seed_offset=100)
    fit = (floor.features(fitted.eta[:, 0], mean, std, deeps), fitted.eta, fitted.u)
    test = (floor.features(held.eta[:, 0], mean, std, deeps), held.eta, held.u)
    rows = {"DMD": per_step_error(dmd, held.eta[:, : H + 1], held.u[:, :H], std).detach()}
    rows.update({f"deep {c}": per_step_error(m, held.eta[:, : H + 1], held.u[:, :H], std).detach()
                 for c, m in zip(args.ckpt, deeps, strict=True)})
    for name, dep in (("linear in u", False), ("state-dependent input", True)):
        rows[f"floor, {name}"] = floor.floor(fit, test, H, mean, std, args.ridge, state_dependent=dep)
    print(f"training data {args.data}; floor fitted on {args.fit_traj} fresh trajectories, "
          f"{test[0].shape[1]} features of η_0; {args.heldout} held-out trajectories\n")
    print("normalised RMS error over steps 1..H (ratio to DMD)\n")
    print("| predictor | H = 10 | H = 30 | H = 50 |\n|---|---:|---:|---:|")
    dmd_rms = {h: float(rows["DMD"][:h].mean().sqrt()) for h in (10, 30, 50)}
    for name, e in rows.items():
        cells = [f"{float(e[:h].mean().sqrt()):.4f} ({float(e[:h].mean().sqrt()) / dmd_rms[h]:.3f})"
                 for h in (10, 30, 50)]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
