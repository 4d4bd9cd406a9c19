"""Deep Koopman vs DMD on the paper's plant: multi-step η prediction and closed loop.

    python scripts/compare_models.py --ckpt outputs/train/RUN/checkpoints/best.ckpt \\
        --data data/paper_many_N2000_T100_seed0.npz [--seeds 200] [--tune]

* DMD (Ψ = [η; 1]) is fitted to the same training dataset as the deep model.
* Prediction: 2000 held-out CE trajectories (``--heldout``; a fresh dataset, seed 1 of the
  same data settings; 200 leave the H = 50 ratio uncertain by about ±0.02), η rolled from
  η_0 with the lifted A, B only; RMS error of η normalised by the training std, over steps
  1..H, for H = 10, 30, 50. ``scripts/prediction_floor.py`` gives the best error any lifted
  linear model can reach on the same trajectories.
* Closed loop: CE-LQR, SOC-LQR (DMD), SOC-LQR (deep), full information; evaluation
  seeds 10000.. (true x0 = 0), medians and 95% bootstrap intervals.
* --tune: for each model, the design's uncertainty weight w is chosen among
  {0.25, 0.5, 1, 2, 4} (``--weights``) by median realised cost on validation seeds 20000.. (distinct from
  the reported ones) with a Hydra sweep of the evaluator,
      python -m deepksoc.evaluate -m eval.uncertainty_weight=0.25,0.5,1,2,4 eval.seed=20000 ...
  then both tuned designs are evaluated on the reported seeds.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import closed_loop_data
import numpy as np
import torch

from deepksoc import data as datasets
from deepksoc import design, evaluate, models, policies, simulate, systems

WEIGHTS = (0.25, 0.5, 1.0, 2.0, 4.0)
METRICS = ["realised_cost", "wide_sense_cost", "estimation_error", "frac_observable"]


def heldout(meta: dict, n_traj: int, horizon: int, system, input_scale: float = 1.0):
    """Fresh CE trajectories of the training data's settings (seed + 1), the inputs scaled."""
    d = meta["data"]
    if d.get("name") == "closed_loop":  # scripts/closed_loop_data.py: the same recipe, seed + 1
        eta, u, _ = closed_loop_data.generate(
            system, policies.load(d["policy_model"]), loops=max(1, n_traj // d["n_starts"]),
            first=d["first"], every=d["every"], n_starts=d["n_starts"], horizon=horizon,
            explore=d["explore"] * input_scale, seed=int(d["seed"]) + 1)
        return eta, u
    g = torch.Generator().manual_seed(int(d["seed"]) + 1)
    mean0, cov0, u = simulate.sample_ce_inputs(
        system, n_traj, horizon,
        input_signal=simulate.GaussianInput(d["input"]["std"]),
        initial_mean=simulate.GaussianMean(d["initial_mean"]["std"]),
        initial_cov=simulate.DiagUniformCov(d["initial_cov"]["low"], d["initial_cov"]["high"]),
        generator=g)
    r = simulate.rollout(system, mean0, cov0, u * input_scale)
    return r.eta.contiguous(), r.u


def load_deep(path):
    """The deep model of a training checkpoint; anything else is refused by name."""
    model = models.load_model(path)
    if model.kind != "deep":
        raise SystemExit(f"--ckpt {path}: a {model.kind} model; pass the best.ckpt of a "
                         f"python -m deepksoc.train run (DMD is fitted here from --data)")
    return model


def per_step_error(model, eta, u, std, H) -> torch.Tensor:
    """Mean squared error of the normalised η at steps 1..H, η rolled from η_0: (H,)."""
    with torch.no_grad():
        pred = model.predict(eta[:, 0], u[:, :H])
    return (((pred[:, 1:] - eta[:, 1 : H + 1]) / std) ** 2).mean((0, 2))


def prediction_error(model, eta, u, std, H) -> float:
    return float(per_step_error(model, eta, u, std, H).mean().sqrt())


def paired(ev, deep: str, dmd: str) -> str:
    """Per-seed realised-cost difference deep − DMD (common random numbers: same noise per seed)."""
    d = ev.column(deep, "realised_cost") - ev.column(dmd, "realised_cost")
    med, lo, hi = evaluate.bootstrap_median(d)
    return (f"paired, per seed: realised_cost deep − DMD median {med:+.3g} [{lo:+.3g}, {hi:+.3g}]; "
            f"deep lower on {np.mean(d[np.isfinite(d)] < 0):.0%} of the seeds")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--seeds", type=int, default=200)
    ap.add_argument("--horizon", type=int, default=1000)
    ap.add_argument("--heldout", type=int, default=2000,
                    help="held-out CE trajectories for the prediction tables")
    ap.add_argument("--tune", action="store_true")
    ap.add_argument("--prediction-only", action="store_true",
                    help="stop after the prediction tables (a quick screen of a training run)")
    ap.add_argument("--val-seeds", type=int, default=50)
    ap.add_argument("--weights", type=float, nargs="+", default=list(WEIGHTS),
                    help="the grid of uncertainty weights w the tuning sweep tries")
    args = ap.parse_args()
    system = systems.make("paper")
    ds = datasets.load(args.data)
    start = time.perf_counter()
    dmd = models.fit_dmd(ds.eta, ds.u)
    t_dmd = time.perf_counter() - start
    deep = load_deep(args.ckpt)
    std = deep.eta_std
    eta_h, u_h = heldout(ds.meta, args.heldout, 60, system)
    print(f"training data {args.data}: {ds.n_traj} x {ds.horizon}; DMD fit {t_dmd:.2f} s\n")
    print(f"## Multi-step η prediction, {args.heldout} held-out CE trajectories (normalised RMS)\n")
    print("| H | DMD | deep | deep / DMD |\n|---:|---:|---:|---:|")
    for H in (10, 30, 50):
        a, b = prediction_error(dmd, eta_h, u_h, std, H), prediction_error(deep, eta_h, u_h, std, H)
        print(f"| {H} | {a:.4f} | {b:.4f} | {b / a:.2f} |")

    print("\n## The same held-out starts, the inputs scaled (0: autonomous CE dynamics)\n")
    print("| input scale | H = 10 deep / DMD | H = 30 | H = 50 |\n|---:|---:|---:|---:|")
    for scale in (0.0, 0.5, 1.0):
        eta_s, u_s = heldout(ds.meta, args.heldout, 60, system, input_scale=scale)
        ratios = [prediction_error(deep, eta_s, u_s, std, H) / prediction_error(dmd, eta_s, u_s, std, H)
                  for H in (10, 30, 50)]
        print(f"| {scale} | " + " | ".join(f"{r:.2f}" for r in ratios) + " |")

    if args.prediction_only:
        return
    K = design.ce_gain(system).K
    soc_dmd = policies.SOCLQR(dmd, design.design_lifted(dmd, "paper").K)
    eta_c, u_c, _ = closed_loop_data.generate(system, soc_dmd, loops=100, first=100, every=100,
                                              n_starts=3, horizon=50, explore=0.0, seed=30)
    print("\n## The same, from the states the closed loop visits\n")
    print("(η at steps 100, 200, 300 of 100 SOC-LQR (DMD, w = 1) closed loops, seeds 70000..,")
    print("x0 = 0; continued in CE mode under the same policy; scripts/closed_loop_data.py)\n")
    print("| H | DMD | deep | deep / DMD |\n|---:|---:|---:|---:|")
    for H in (10, 30, 50):
        a, b = prediction_error(dmd, eta_c, u_c, std, H), prediction_error(deep, eta_c, u_c, std, H)
        print(f"| {H} | {a:.4f} | {b:.4f} | {b / a:.2f} |")

    base = {"ce_lqr": policies.CELQR(K), "full_information": policies.FullInformationLQR(K)}

    def soc(model, w):
        return policies.SOCLQR(model, design.design_lifted(model, "paper", uncertainty_weight=w).K)

    def table(pols, seed, n):
        ev = evaluate.evaluate(system, pols, n_seeds=n, horizon=args.horizon, seed=seed, x0="zero")
        return ev

    print(f"\n## Closed loop, paper weighting w = 1, {args.seeds} seeds x {args.horizon} steps\n")
    ev = table({**base, "soc_lqr_dmd": soc(dmd, 1.0), "soc_lqr_deep": soc(deep, 1.0)}, 10_000,
               args.seeds)
    print(evaluate.summary_table(ev, METRICS))
    print("\n" + paired(ev, "soc_lqr_deep", "soc_lqr_dmd"))
    if not args.tune:
        return
    tmp = Path(tempfile.mkdtemp(prefix="deepksoc-tune-"))
    dmd_path = models.save_model(dmd, tmp / "dmd.pt")
    res = design.design_lifted(dmd, "paper")
    models.save_gain(models.gain_path_for(dmd_path), res.K, res.report,
                     {"weighting": "paper", "Q": "identity", "R": "identity",
                      "uncertainty_weight": 1.0, "discount": None}, dmd_path)
    sweep = [sys.executable, "-m", "deepksoc.evaluate", "-m",
             "eval.uncertainty_weight=" + ",".join(str(w) for w in args.weights),
             "eval.seed=20000", f"eval.n_seeds={args.val_seeds}", f"eval.horizon={args.horizon}",
             "eval.policies=[]", f"+eval.models.dmd={dmd_path}", f"+eval.models.deep={args.ckpt}",
             "eval.progress=false", f"hydra.sweep.dir={tmp / 'sweep'}"]
    print(f"\n## Tuning w on validation seeds 20000.. ({args.val_seeds} seeds): Hydra sweep\n")
    print("    " + " ".join(sweep[1:]) + "\n")
    subprocess.run(sweep, check=True, capture_output=True, text=True)
    print("| w | DMD realised (median) | deep realised (median) |\n|---:|---:|---:|")
    best = {}
    for job, w in enumerate(args.weights):
        with open(tmp / "sweep" / str(job) / "results.csv") as fh:
            rows = list(csv.DictReader(fh))
        row = {name: float(np.nanmedian([float(r["realised_cost"]) for r in rows
                                         if r["policy"] == name])) for name in ("dmd", "deep")}
        for name, v in row.items():
            if np.isfinite(v) and v < best.get(name, (None, np.inf))[1]:
                best[name] = (w, v)
        print(f"| {w} | {row['dmd']:.3g} | {row['deep']:.3g} |")
    print(f"\nchosen: DMD w = {best['dmd'][0]}, deep w = {best['deep'][0]}\n")
    ev = table({**base, "soc_lqr_dmd_tuned": soc(dmd, best["dmd"][0]),
                "soc_lqr_deep_tuned": soc(deep, best["deep"][0])}, 10_000, args.seeds)
    print(evaluate.summary_table(ev, METRICS))
    print("\n" + paired(ev, "soc_lqr_deep_tuned", "soc_lqr_dmd_tuned"))


if __name__ == "__main__":
    main()
