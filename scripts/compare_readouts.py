"""The read-outs compared: fixed gains against gains scheduled on the belief (issue 22's numbers).

For each system and filter: CE data (``conf/data/<system>.yaml`` where there is one, else
``data=many``); a linear DMD model (Ψ = [η; 1], its LQR gain) and a bilinear one
(``model=bilinear_dmd``) under every read-out (``design.readout=lqr|sdre|ilqr|finite_horizon``,
the last with the evaluation's horizon); with ``--deep-epochs`` the deep model (its LQR gain) and
the deep bilinear one (``model.bilinear=true``: lqr, sdre, ilqr); with ``--search-epochs`` the
policy searches; beside CE-LQR, ``ce_sdre`` and the full-information floor; on ``--seeds`` seeds
of the system's evaluation (its ``eval`` and, for the unknown gain, ``cost=unknown_gain``:
Q = diag(1, 0)). Prints, per policy, the mean, median and max realised cost, the fraction of
seeds diverged, the fraction of steps on the fallback gain and the online compute per step per
trajectory, and the paired difference against ``--against``; then each lifted policy's design
check (``deepksoc.design_check``, computed afresh); ``--mpc-seeds`` runs the belief MPC
with the scheduled read-outs on that many seeds, paired against it. Each evaluation is kept
under ``--out``; a rerun reuses what is done.

    python scripts/compare_readouts.py [--systems unknown_gain paper] [--filters ekf ukf]
        [--seeds 1000] [--horizon 200] [--out outputs/readouts] [--deep-epochs 5]
        [--search-epochs 12] [--mpc-seeds 100]
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np

from deepksoc import costs, evaluation, filters, models, policies, systems
from deepksoc.config import container
from deepksoc.costs import Cost
from deepksoc.design import readouts
from deepksoc.design_check import DesignGapWarning
from deepksoc.pipeline import compare, compose, steps

BESIDE_MPC = ("ce_sdre", "soc_bilinear_sdre", "soc_bilinear_ilqr")


def check_rows(made: dict, system, dataset: Path) -> list[str]:
    """The design check of every lifted policy (:mod:`deepksoc.design_check`), computed afresh
    from its model and gain file (a gain file designed before the check records none, and the
    design step reuses a gain of the same design), on beliefs of the CE data."""
    node = container(compose("design", []).design)
    out = ["| policy | predicted | CE rollout | stationary gain's CE rollout | gap | flagged |",
           "|---|---:|---:|---:|---:|---|"]
    for name, (model_path, gain) in made.items():
        if gain is None:
            continue
        blob = models.load_gain(gain)
        model = models.load_model(model_path)
        result = readouts.Design(K=blob["K"], P=blob["P"], report=blob["report"],
                                 schedule=blob.get("schedule"))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DesignGapWarning)
            c = steps.checked_design(model, system, Cost.from_record(blob["cost"]),
                                     blob["design"], result, node, str(model_path),
                                     dataset=str(dataset))
        base = f"{c['baseline']:.4g}" if "baseline" in c else "–"
        out.append(f"| {name} | {c['predicted']:.4g} | {c['rollout']:.4g} | {base} | "
                   f"{c['gap']:+.3g} | {'yes' if c['flagged'] else 'no'} |")
    return out


def row(ev, policy: str, against: str | None) -> str:
    cost = ev.column(policy, "realised_cost")
    ok = np.isfinite(cost)
    fallback = np.nanmean(ev.column(policy, "fallback_steps"))
    compute = np.nanmedian(ev.column(policy, "online_compute"))
    paired = "–"
    if against and policy != against:
        diff = cost - ev.column(against, "realised_cost")
        both = np.isfinite(diff)
        if both.any():
            lo, hi = np.percentile(_boot_means(diff[both]), [2.5, 97.5])
            paired = f"{diff[both].mean():+.3g} [{lo:+.3g}, {hi:+.3g}]"
    return (f"| {policy} | {ok.sum()} | {np.mean(cost[ok]):.4g} | {np.median(cost[ok]):.4g} | "
            f"{np.max(cost[ok]):.4g} | {1 - ok.mean():.3f} | {fallback:.3f} | {compute:.2e} | "
            f"{paired} |")


def _boot_means(x: np.ndarray, n: int = 2000) -> np.ndarray:
    rng = np.random.default_rng(0)
    return x[rng.integers(0, len(x), (n, len(x)))].mean(1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", nargs="+", default=["unknown_gain"],
                    help="systems to compare (default: unknown_gain)")
    ap.add_argument("--filters", nargs="+", default=["ekf", "ukf"],
                    help="filters to run with (default: ekf ukf)")
    ap.add_argument("--seeds", type=int, default=1000, help="evaluation seeds (default: 1000)")
    ap.add_argument("--horizon", type=int, default=None, help="default: the system's eval horizon")
    ap.add_argument("--against", default="ce_sdre",
                    help="the paired differences' reference (default: ce_sdre)")
    ap.add_argument("--out", type=Path, default=Path("outputs/readouts"),
                    help="where the models and evaluations are kept (default: outputs/readouts)")
    ap.add_argument("--deep-epochs", type=int, default=0,
                    help="also train deep models (linear and bilinear) for this many epochs "
                         "(default: 0, none)")
    ap.add_argument("--search-epochs", type=int, default=0,
                    help="also run the policy searches (affine, MLP) for this many epochs "
                         "(default: 0, none)")
    ap.add_argument("--mpc-seeds", type=int, default=0,
                    help="also run the belief MPC with the scheduled read-outs on this many "
                         "seeds (default: 0, none)")
    args = ap.parse_args()
    for name in args.systems:
        cost_name = compare.option("cost", name, "paper")
        cfg = compare.evaluate_config(name)
        e, system, cost = cfg.eval, systems.build(cfg.system), costs.build(cfg.cost)
        horizon = args.horizon or int(e.horizon)
        settings = {**evaluation.run_settings(e), "cost": cost}
        node_check = container(compose("design", []).design)["check"]
        for filt_name in args.filters:
            here = args.out / name / filt_name
            here.mkdir(parents=True, exist_ok=True)
            start = time.perf_counter()
            filt = filters.build(filt_name, system)
            pols = {p: policies.build(cfg.policy[p], system=system, filter=filt, cost=cost, name=p)
                    for p in ("ce_lqr", "ce_sdre", "full_information")}
            made = compare.readout_models(name, filt_name, here, horizon, cost_name, e=e,
                                          deep_epochs=args.deep_epochs,
                                          search_epochs=args.search_epochs)
            for p, (model, gain) in made.items():
                pols[p] = policies.load(model, gain)
            tag = f"{args.seeds}x{horizon}-deep{args.deep_epochs}-search{args.search_epochs}"
            ev = compare.cached_evaluation(here / f"readouts-{tag}.json",
                                           lambda: evaluation.evaluate(
                system, pols, n_seeds=args.seeds, horizon=horizon, seed=int(e.seed),
                filter=filt, progress=steps.on_terminal(), **settings))
            print(f"\n{name}, {filt.describe()}, {args.seeds} seeds × {horizon} steps "
                  f"({time.perf_counter() - start:.0f} s, reused where done); paired: policy − "
                  f"{args.against}, mean [95% bootstrap interval] over seeds where both finite")
            print("| policy | finite seeds | mean | median | max | diverged | fallback steps | "
                  "online compute (s) | paired mean difference |")
            print("|---|---:|---:|---:|---:|---:|---:|---:|---|")
            against = args.against if args.against in pols else None
            for p in pols:
                print(row(ev, p, against))
            print(f"\ndesign checks ({system.name}, {filt.describe()}: "
                  f"{node_check['beliefs']} beliefs of the CE data × {node_check['horizon']} "
                  f"steps; flagged: CE rollout dearer than predicted, or than the stationary "
                  f"gain's, by more than {node_check['max_gap']})")
            print("\n".join(check_rows(made, system, here / "ce.npz")))
            if args.mpc_seeds:
                beside = {p: pols[p] for p in BESIDE_MPC if p in pols}
                beside["mpc"] = policies.build(cfg.policy.mpc, system=system, filter=filt,
                                               cost=cost, name="mpc")
                mpc_ev = compare.cached_evaluation(
                    here / f"mpc-{args.mpc_seeds}x{horizon}.json", lambda: evaluation.evaluate(
                        system, beside, n_seeds=args.mpc_seeds, horizon=horizon,
                        seed=int(e.seed), filter=filt, progress=steps.on_terminal(), **settings))
                print(f"\nthe MPC's seeds ({args.mpc_seeds} × {horizon}; conf/policy/mpc.yaml); "
                      f"paired: policy − mpc")
                print("| policy | finite seeds | mean | median | max | diverged | fallback steps "
                      "| online compute (s) | paired mean difference |")
                print("|---|---:|---:|---:|---:|---:|---:|---:|---|")
                for p in beside:
                    print(row(mpc_ev, p, "mpc"))


if __name__ == "__main__":
    main()
