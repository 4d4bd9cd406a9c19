"""CE-mode training data from the states a closed loop visits ("train where the controller lives").

    python scripts/closed_loop_data.py --model data/models/dmd-paper_many_N2000_T100_seed0.pt \\
        [--loops 100] [--first 100] [--every 20] [--starts 20] [--horizon 100] \\
        [--explore 0.3] [--seed 0] [--out data/paper_closedloop_....npz]

The policy (a model file with its gain, ``deepksoc.policies.load``) runs against the real
plant and the real eKF from x0 = 0 for ``--loops`` seeds (seeds 40000 + 1000·seed + i,
distinct from the evaluation and validation seeds). At ``--starts`` steps, ``--every`` apart
from step ``--first`` on, its η starts a trajectory of ``--horizon`` steps in CE mode under
the same policy plus N(0, explore²) exploration. The result is an ordinary dataset (same
format, split by trajectory in training); its metadata records how it was made, and
``scripts/compare_models.py`` draws its held-out set the same way with seed + 1.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from deepksoc import data, ekf, evaluate, info_state, policies, simulate, systems


def generate(system, policy, *, loops: int, first: int, every: int, n_starts: int, horizon: int,
             explore: float, seed: int):
    """(η (N, horizon+1, d), u (N, horizon, m)): CE-mode closed loops from closed-loop states.

    The starts are η of measured-mode closed loops (real plant, real eKF); from each, the
    information state evolves in CE mode (zero innovation, the dynamics the lifted model and
    the design assume) under u = policy(η) + N(0, explore²).
    """
    if min(loops, every, n_starts, horizon) < 1 or first < 0 or explore < 0:
        raise ValueError("loops, every, starts, horizon must be >= 1, first >= 0, explore >= 0")
    starts = [first + i * every for i in range(n_starts)]
    base = 40_000 + 1000 * seed
    noise = evaluate.seed_noise(system, range(base, base + loops), max(starts) + 1, x0="zero")
    run = simulate.closed_loop(system, policy, noise)
    bad = (run.diverged >= 0).nonzero().flatten().tolist()
    if bad:
        raise RuntimeError(f"closed loops {bad[:10]} diverged under the policy")
    mean, cov = info_state.decode(torch.cat([run.eta[:, k] for k in starts]))
    g = torch.Generator().manual_seed(seed)
    etas, us = [info_state.encode(mean, cov)], []
    for _ in range(horizon):
        u = policy(mean, cov)
        u = u + explore * torch.randn(u.shape, generator=g, dtype=u.dtype)
        mean, cov = ekf.step(system, mean, cov, u)
        etas.append(info_state.encode(mean, cov))
        us.append(u)
    return torch.stack(etas, 1), torch.stack(us, 1), starts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="model file or checkpoint with its gain")
    ap.add_argument("--loops", type=int, default=100)
    ap.add_argument("--first", type=int, default=100)
    ap.add_argument("--every", type=int, default=20)
    ap.add_argument("--starts", type=int, default=20, help="start points per closed loop")
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--explore", type=float, default=0.3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out")
    args = ap.parse_args()
    system = systems.make("paper")
    policy = policies.load(args.model)
    eta, u, starts = generate(system, policy, loops=args.loops, first=args.first, every=args.every,
                              n_starts=args.starts, horizon=args.horizon, explore=args.explore,
                              seed=args.seed)
    out = Path(args.out or f"data/paper_closedloop_N{eta.shape[0]}_T{args.horizon}_seed{args.seed}.npz")
    meta = {"system": system.params(), "seed": args.seed, "mode": "certainty-equivalence",
            "data": {"name": "closed_loop", "policy_model": str(args.model), "loops": args.loops,
                     "first": args.first, "every": args.every, "n_starts": args.starts,
                     "horizon": args.horizon, "explore": args.explore, "seed": args.seed,
                     "n_traj": int(eta.shape[0])}}
    data.save(out, eta, u, meta)
    print(data.load(out).summary())
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
