"""How many Gauss–Hermite nodes the lookahead needs: its Q(b, u) and chosen input under K nodes
against a fine rule, on a fitted value with the narrow features a dual problem's value has.

For a fitted value file (``adp``/``adp_grid``, e.g. the benchmark's
outputs/benchmark/astrom_helmersson_b00/ekf/adp_grid/value.pt), at beliefs over (η, β) at
P = 1 and the first step, Q(b, u) of every candidate input is computed with K nodes and with
``--fine`` nodes. Printed per K: the largest |ΔQ| over beliefs and candidates relative to Q's
spread, and the loss of the input K nodes choose valued by the fine rule (Q_fine(u_K) −
min_u Q_fine(u), mean and max) — the number that says whether a fixed rule misses a peak.

    python scripts/quadrature_error.py VALUE_FILE [--nodes 3 5 7 9] [--fine 81]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from deepksoc import policies
from deepksoc.policies.lookahead import gauss_hermite


def beliefs(points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(ŷ, b̂) over η ∈ [0, 4], β ∈ [−2, 2] at P = 1, y measured."""
    E, B = np.meshgrid(np.linspace(0.0, 4.0, points), np.linspace(-2.0, 2.0, points))
    mean = torch.tensor(np.stack([E.ravel(), B.ravel()], -1), dtype=torch.float64)
    cov = torch.zeros(len(mean), 2, 2, dtype=torch.float64)
    cov[:, 0, 0], cov[:, 1, 1] = 1e-6, 1.0
    return mean, cov


def q_table(policy, mean, cov, nodes: int, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Q (B, G) of every candidate of the policy's grid under ``nodes`` nodes, and the inputs."""
    policy.eps, policy.weights = gauss_hermite(nodes, policy.system.output_dim)
    B, G = mean.shape[0], policy.grid.shape[0]
    u = (policy.grid.to(mean)[None] * policy.input_scale(mean, cov)[:, None]).reshape(B * G, -1)
    rep = lambda t: t.repeat_interleave(G, 0)  # noqa: E731
    with torch.no_grad():
        q = policy.q_values(rep(mean), rep(cov), u, steps, policy.depth)
    return q.reshape(B, G), u.reshape(B, G, -1)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("value", help="a fitted value file (adp.save; the benchmark's value.pt)")
    ap.add_argument("--nodes", type=int, nargs="+", default=[3, 5, 7, 9],
                    help="the rules compared (3 5 7 9)")
    ap.add_argument("--fine", type=int, default=81, help="the reference rule's nodes (81)")
    ap.add_argument("--points", type=int, default=21, help="beliefs per axis (21)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    policy = policies.load(a.value)
    steps = None if policy.horizon is None else policy.horizon - 1
    mean, cov = beliefs(a.points)
    fine, _ = q_table(policy, mean, cov, a.fine, steps)
    spread = float((fine.max(1).values - fine.min(1).values).median())
    best = fine.min(1).values
    print(f"{len(mean)} beliefs × {fine.shape[1]} inputs, the first step; fine rule {a.fine} "
          f"nodes; min_u Q (median) {float(best.median()):.4g}, Q's spread over the inputs "
          f"(median) {spread:.4g}")
    print(f"{'nodes':>5} {'max |ΔQ|/spread':>16} {'loss mean':>10} {'loss max':>10}")
    for k in a.nodes:
        q, _ = q_table(policy, mean, cov, k, steps)
        chosen = fine.gather(1, q.argmin(1, keepdim=True))[:, 0]
        loss = chosen - best
        print(f"{k:>5} {float((q - fine).abs().max()) / spread:>16.3g} "
              f"{float(loss.mean()):>10.3g} {float(loss.max()):>10.3g}")


if __name__ == "__main__":
    main()
