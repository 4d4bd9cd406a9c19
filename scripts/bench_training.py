"""Training-step time of ``experiment=paper_deep`` (one thread, float32): the step as it trains
(the baseline) beside its variants, each timed in the same run over the same batches: φ
compiled, the whole loss compiled (compilation apart), a larger batch, batches of whole
trajectories (``datamodule.batch_by=trajectory``) and the bilinear model (``model.bilinear=true``,
its rollout's input term Σ_j u_j N_j Ψ at every step), per window of the data.

    python scripts/bench_training.py [--steps 40] [--variants eager phi loss batch1024 trajectory bilinear]
"""

from __future__ import annotations

import argparse
import time

import lightning as L
import torch

from deepksoc import config, filters, systems
from deepksoc.pipeline import compose, training

VARIANTS = ("eager", "phi", "loss", "batch1024", "trajectory", "bilinear")


def step_time(variant: str, steps: int) -> tuple[float, float, int]:
    """(seconds per step, first call's seconds, windows per step) of ``variant``."""
    overrides = ["experiment=paper_deep"]
    if variant == "batch1024":
        overrides.append("datamodule.batch_size=1024")
    if variant == "trajectory":
        overrides.append("datamodule.batch_by=trajectory")
    if variant == "bilinear":
        overrides.append("model.bilinear=true")
    cfg = compose("train", overrides)
    L.seed_everything(0)
    dm = config.instantiate(cfg.datamodule, "datamodule", path=str(training.dataset_path(cfg)))
    dm.setup("fit")
    system = systems.build("paper")
    module = training.build_module(cfg, system, filters.build("ekf", system), dm).float()
    if variant == "phi":
        module.model.phi = torch.compile(module.model.phi)
    if variant == "loss":
        module._losses = torch.compile(module._losses)
    opt = torch.optim.Adam(module.parameters(), lr=3e-3)
    batches = iter(dm.train_dataloader())

    def one():
        batch = next(batches)
        out = module._losses(batch)
        opt.zero_grad()
        out["total"].backward()
        opt.step()
        return batch

    start = time.perf_counter()
    batch = one()
    first = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(steps):
        one()
    windows = (batch.eta.shape[0] * batch.starts.shape[0] if variant == "trajectory"
               else batch[0].shape[0])
    return (time.perf_counter() - start) / steps, first, windows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40, help="timed steps per variant (40)")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS,
                    help="what to time (all of them)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = {v: step_time(v, args.steps) for v in args.variants}
    base = rows.get("eager")
    print(f"torch {torch.__version__}, 1 thread, experiment=paper_deep, float32, "
          f"{args.steps} steps each\n")
    print("| variant | ms per step | windows per step | µs per window | × eager per window "
          "| first step (s) |")
    print("|---|---:|---:|---:|---:|---:|")
    for v, (t, first, w) in rows.items():
        ratio = f"{base[0] / base[2] / (t / w):.2f}" if base else "–"
        print(f"| {v} | {1e3 * t:.1f} | {w} | {1e6 * t / w:.0f} | {ratio} | {first:.1f} |")


if __name__ == "__main__":
    main()
