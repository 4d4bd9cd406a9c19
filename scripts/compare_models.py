"""Deep Koopman vs DMD on the paper's plant: multi-step η prediction and closed loop.

    python scripts/compare_models.py --ckpt outputs/train/RUN/checkpoints/best.ckpt \\
        --data data/paper_many_N2000_T100_seed0.npz [--seeds 200] [--tune]

* DMD (``conf/model/dmd.yaml``: Ψ = [η; 1]) is fitted to the same training dataset as the deep model.
* Prediction: ``--heldout`` fresh CE trajectories of the training data's recipe, seed + 1
  (``deepksoc.data.regenerate``), η rolled from η_0 with the lifted A, B only
  (``deepksoc.models.prediction``); RMS error of η normalised by the training std over steps
  1..H, for H = 10, 30, 50. ``scripts/prediction_floor.py`` gives the best error any lifted
  linear model can reach on the same trajectories.
* Closed loop (``conf/eval/default.yaml``: seeds 10000.., true x0 = 0): CE-LQR, SOC-LQR (DMD),
  SOC-LQR (deep), full information; medians with 95% BCa intervals, and the paired per-seed
  difference deep − DMD.
* --tune: for each model the design's uncertainty weight w is chosen from ``--weights`` by
  median realised cost on validation seeds 20000.. with a Hydra sweep of the evaluator,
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

import numpy as np
import torch

from deepksoc import config, design, evaluate, models, policies, simulate, systems
from deepksoc import data as datasets
from deepksoc.config import compose, plain
from deepksoc.models.prediction import rms_error

WEIGHTS = (0.25, 0.5, 1.0, 2.0, 4.0)
METRICS = ["realised_cost", "wide_sense_cost", "design_objective", "estimation_error",
           "frac_observable"]
HORIZONS = (10, 30, 50)


def prediction_table(dmd, deep, eta, u, std) -> None:
    print("| H | DMD | deep | deep / DMD |\n|---:|---:|---:|---:|")
    for H in HORIZONS:
        a, b = rms_error(dmd, eta, u, std, H), rms_error(deep, eta, u, std, H)
        print(f"| {H} | {a:.4f} | {b:.4f} | {b / a:.2f} |")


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
    dmd = config.build("model/dmd")(ds.eta, ds.u)
    t_dmd = time.perf_counter() - start
    deep = models.load_deep(args.ckpt)
    std = deep.eta_std
    held = datasets.regenerate(ds.meta, system, n_traj=args.heldout, horizon=60)
    print(f"training data {args.data}: {ds.n_traj} x {ds.horizon}; DMD fit {t_dmd:.2f} s\n")
    print(f"## Multi-step η prediction, {args.heldout} held-out CE trajectories (normalised RMS)\n")
    prediction_table(dmd, deep, held.eta, held.u, std)

    print("\n## The same held-out starts, the inputs scaled (0: autonomous CE dynamics)\n")
    print("| input scale | H = 10 deep / DMD | H = 30 | H = 50 |\n|---:|---:|---:|---:|")
    for scale in (0.0, 0.5, 1.0):
        r = datasets.regenerate(ds.meta, system, n_traj=args.heldout, horizon=60, input_scale=scale)
        ratios = [rms_error(deep, r.eta, r.u, std, H) / rms_error(dmd, r.eta, r.u, std, H)
                  for H in HORIZONS]
        print(f"| {scale} | " + " | ".join(f"{v:.2f}" for v in ratios) + " |")
    if args.prediction_only:
        return

    design_cfg = compose("design", ["model_path=unused"]).design
    e = compose("evaluate").eval

    def soc(model, w):
        return policies.soc_lqr(model, {**config.container(design_cfg), "uncertainty_weight": w})

    soc_dmd = soc(dmd, float(design_cfg.uncertainty_weight))
    recipe = simulate.ClosedLoopStates(policy=soc_dmd, first=100, every=100, starts=3,
                                       allow_system_mismatch=False)
    visited = recipe(system, n_traj=300, horizon=50,
                     input_signal=simulate.GaussianInput(std=0.0, mean=0.0),
                     initial_mean=simulate.GaussianMean(std=0.0, mean=0.0),
                     initial_cov=simulate.ScaledPriorCov(low=1.0, high=1.0),
                     generator=torch.Generator().manual_seed(30), filter=ds.filter,
                     compile="auto")
    print("\n## The same, from the states the closed loop visits\n")
    print("(η at steps 100, 200, 300 of 100 SOC-LQR (DMD, design=paper) closed loops from x0 = 0,")
    print("continued in CE mode under the same policy: deepksoc.simulate.ClosedLoopStates, seed 30)\n")
    prediction_table(dmd, deep, visited.eta, visited.u, std)

    K = design.ce_gain(system, plain(e.Q), plain(e.R)).K
    base = {"ce_lqr": policies.CELQR(K, plain(e.Q), plain(e.R)),
            "full_information": policies.FullInformationLQR(K, plain(e.Q), plain(e.R))}

    def table(pols, seed, n):
        return evaluate.evaluate(system, pols, n_seeds=n, horizon=args.horizon, seed=seed,
                                 filter=ds.filter, **evaluate.run_settings(e))

    w0 = float(design_cfg.uncertainty_weight)
    print(f"\n## Closed loop, design=paper (w = {w0:g}), {args.seeds} seeds x {args.horizon} steps\n")
    ev = table({**base, "soc_lqr_dmd": soc_dmd, "soc_lqr_deep": soc(deep, w0)}, int(e.seed),
               args.seeds)
    print(evaluate.summary_table(ev, METRICS))
    print("\n" + evaluate.paired_text(ev, "soc_lqr_deep", "soc_lqr_dmd"))
    if not args.tune:
        return
    tmp = Path(tempfile.mkdtemp(prefix="deepksoc-tune-"))
    dmd_path = models.save_model(dmd, tmp / "dmd.pt", {"system": system.params()})
    res = design.from_config(dmd, design_cfg)
    models.save_gain(models.gain_path_for(dmd_path), res.K, res.report,
                     config.container(design_cfg), dmd_path)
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
                "soc_lqr_deep_tuned": soc(deep, best["deep"][0])}, int(e.seed), args.seeds)
    print(evaluate.summary_table(ev, METRICS))
    print("\n" + evaluate.paired_text(ev, "soc_lqr_deep_tuned", "soc_lqr_dmd_tuned"))


if __name__ == "__main__":
    main()
