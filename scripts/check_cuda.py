"""The CUDA path, checked in one short run (issue 35 item 6): the deep model of
``experiment=paper_deep`` trained a few epochs with ``trainer=gpu`` — its closed-loop validation
on, its checkpoint designed and evaluated — beside the same training on the CPU, on one small CE
dataset of the paper's plant. Without a CUDA device the GPU half is skipped with a message (exit
0); ``--device cpu`` runs the check's own logic twice on the CPU. The closed loop and the fused
filter kernels run on the CPU in both halves: the simulator has no device argument.

    python scripts/check_cuda.py [--epochs 2] [--n-traj 400] [--out outputs/check_cuda]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from deepksoc import policies
from deepksoc.pipeline.problem import Problem

# float32 training on another device: not bit for bit, but one loss within this of the other's
TOLERANCE = 0.1


def _trained(problem: Problem, dataset: Path, out: Path, trainer: str, epochs: int) -> dict:
    start = time.perf_counter()
    result = problem.train(dataset, out, {
        "trainer.max_epochs": epochs, "callbacks.closed_loop.n_seeds": 5,
        "callbacks.closed_loop.horizon": 200}, groups={"experiment": "paper_deep", "trainer": trainer})
    realised = problem.evaluate({"deep": policies.load(result["best"], result["gain"])},
                                n_seeds=20, horizon=200).column("deep", "realised_cost")
    return {"trainer": trainer, "epochs": result["metrics"]["epochs"],
            "seconds": time.perf_counter() - start,
            "val_multistep": result["metrics"]["val_multistep"],
            "val_realised_cost": result["metrics"]["val_realised_cost"],
            "evaluated": float(np.mean(realised))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", choices=["cuda", "cpu"], default="cuda",
                    help="the second half's trainer: cuda (trainer=gpu) or cpu (default cuda)")
    ap.add_argument("--epochs", type=int, default=2, help="epochs of each training (default 2)")
    ap.add_argument("--n-traj", type=int, default=400, help="CE trajectories of the data (default 400)")
    ap.add_argument("--out", type=Path, default=Path("outputs/check_cuda"),
                    help="where the data and both runs go (default outputs/check_cuda)")
    args = ap.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        print("check_cuda: no CUDA device here (torch.cuda.is_available() is False): the GPU "
              "half is skipped; run this where a GPU is lent, or --device cpu for the check's "
              "own logic")
        return 0
    problem = Problem.named("paper")
    dataset = problem.dataset(args.out / "ce.npz", {"data.n_traj": args.n_traj})
    rows = [_trained(problem, dataset, args.out / "cpu", "cpu", args.epochs),
            _trained(problem, dataset, args.out / args.device, "gpu" if args.device == "cuda"
                     else "cpu", args.epochs)]
    rows[1]["trainer"] = args.device
    print("| trainer | epochs | seconds | val/multistep | val/realised_cost | evaluated (20 seeds) |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['trainer']} | {r['epochs']} | {r['seconds']:.1f} | {r['val_multistep']:.4g} | "
              f"{r['val_realised_cost']:.4g} | {r['evaluated']:.4g} |")
    a, b = rows[0]["val_multistep"], rows[1]["val_multistep"]
    ok = all(math.isfinite(r[k]) for r in rows for k in ("val_multistep", "val_realised_cost",
                                                        "evaluated"))
    ok = ok and abs(a - b) <= TOLERANCE * abs(a)
    print(f"check_cuda: {'passed' if ok else 'FAILED'} (val/multistep {b:.4g} against the CPU's "
          f"{a:.4g}, tolerance {TOLERANCE:.0%})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
