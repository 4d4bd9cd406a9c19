"""The input over the belief on Åström–Helmersson, controller beside controller: what a dual
controller does that a cautious one does not (docs/dual-control.md's figure).

Every controller is asked for its first input (all the run's steps to go) at beliefs
(ŷ, b̂, P) with P = ``--P``, over a grid of η = ŷ/σ and β = b̂/√P; the map shows the input in
the belief's natural unit, ν = u√P (the dual law's and the DP's variable). The fitted values
(``adp``, ``adp_grid``) are fitted once into ``--runs`` (or the benchmark's folders where they
are there) and reused.

    python scripts/dual_control_map.py [--problem astrom_helmersson_b00]
        [--controllers dp_ah dual_ah cautious adp_grid lookahead] [--out docs/figures/dual_control_map.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from deepksoc.pipeline.problem import Problem

CONTROLLERS = ("dp_ah", "dual_ah", "cautious", "adp_grid", "adp")


def input_map(policy, eta: np.ndarray, beta: np.ndarray, P: float) -> np.ndarray:
    """ν = u√P of ``policy``'s first decision at every (η, β) (rows β, columns η)."""
    E, Bt = np.meshgrid(eta, beta)
    mean = torch.tensor(np.stack([E.ravel(), Bt.ravel() * np.sqrt(P)], -1), dtype=torch.float64)
    cov = torch.zeros(len(mean), 2, 2, dtype=torch.float64)
    cov[:, 0, 0], cov[:, 1, 1] = 1e-6, P  # y measured, as every decision of the run reads it
    policy.reset()
    with torch.no_grad():
        u = policy(mean, cov)
    return (u[:, 0].numpy() * np.sqrt(P)).reshape(E.shape)


def build(problem: Problem, option: str, runs: Path):
    """The controller of ``option`` (a fitted one fitted, or reused, in ``runs/<option>``)."""
    if problem.fits(option):
        return problem.fitted_policy(option, runs / option)
    return problem.policy(option)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="astrom_helmersson_b00",
                    help="a conf/benchmark problem of the unknown-gain integrator (astrom_helmersson_b00)")
    ap.add_argument("--controllers", nargs="+", default=list(CONTROLLERS),
                    help="conf/policy options, one panel each (dp_ah dual_ah cautious adp_grid adp)")
    ap.add_argument("--P", type=float, default=1.0, help="the gain's variance of the beliefs shown (1.0)")
    ap.add_argument("--points", type=int, default=41, help="grid points per axis (41)")
    ap.add_argument("--clip", type=float, default=3.0,
                    help="the colour scale's end, |ν| (3.0: CE's −η/β passes any scale near β = 0)")
    ap.add_argument("--runs", type=Path, default=Path("outputs/dual_control_map"),
                    help="where the fitted values are fitted once and reused (outputs/dual_control_map)")
    ap.add_argument("--out", type=Path, default=Path("outputs/dual_control_map/map.png"),
                    help="the figure (outputs/dual_control_map/map.png)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    problem = Problem.named(a.problem)
    eta, beta = np.linspace(0.0, 4.0, a.points), np.linspace(-2.0, 2.0, a.points)
    maps = {c: input_map(build(problem, c, a.runs), eta, beta, a.P) for c in a.controllers}
    for c, m in maps.items():  # the table: ν along β at η = 1 (the map's middle row of interest)
        j = int(np.argmin(abs(eta - 1.0)))
        print(f"{c:>12s}  ν(η=1, β=0) {m[len(beta) // 2, j]:+.3f}   ν(η=1, β=1) "
              f"{m[int(np.argmin(abs(beta - 1.0))), j]:+.3f}")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(maps), figsize=(3.2 * len(maps), 3.0), sharey=True,
                             squeeze=False)
    top = a.clip
    for ax, (c, m) in zip(axes[0], maps.items(), strict=True):
        im = ax.pcolormesh(eta, beta, np.clip(m, -top, top), cmap="RdBu_r", vmin=-top, vmax=top,
                           shading="auto")
        ax.set_title(c)
        ax.set_xlabel("η = ŷ/σ")
    axes[0, 0].set_ylabel("β = b̂/√P")
    fig.colorbar(im, ax=axes[0].tolist(), label="ν = u√P")
    fig.suptitle(f"{problem.description}: the first input at P = {a.P:g}", fontsize=9, y=1.06)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110, bbox_inches="tight")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
