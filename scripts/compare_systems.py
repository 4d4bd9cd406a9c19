"""Beyond the paper's example: every controller on one system, with the eKF and the UKF.

For each filter this runs the whole method on ``--system`` and the baselines around it:

1. CE-mode data of that filter (``conf/data/<system>.yaml`` where it exists, ``data=many``
   otherwise), DMD (Ψ = [η; 1], with the ridge of 10⁻⁹ that the
   deep model's DMD start uses: in the light-dark data Σ stays diagonal, so one coordinate of η
   is identically zero) fitted and its gain designed, the deep Koopman model trained
   (``--deep-epochs``) on the same data;
2. each lifted model's uncertainty weight w tuned on validation seeds 20000.. (median realised
   cost over ``--val-seeds`` seeds, grid ``--weights``);
3. direct policy search, affine and MLP (``python -m deepksoc.search``, ``--search-epochs``), on
   the system's closed loop: episodes as long as the evaluation's horizon (at most 300 steps,
   then 50 steps of burn-in) and its initial state;
4. the closed loop of CE-LQR, SOC-LQR (DMD), SOC-LQR (deep), policy search (affine, MLP) and
   full information on the evaluation seeds, with a bootstrap particle filter beside the
   policy's filter; the evaluation settings are ``conf/eval/<system>.yaml`` where it exists
   (``conf/eval/default.yaml`` otherwise).

It prints the tuning, one table (medians with 95% intervals), the paired deep − DMD realised
cost per seed, and how far each controller's realised cost is from the ceiling (the better
search policy). Each step's files go to ``--out`` (default ``outputs/compare/<system>``); a
rerun reuses the finished ones, so a killed comparison picks up where it stopped.

    python scripts/compare_systems.py --system light_dark
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from deepksoc import data as datasets
from deepksoc import design, evaluate, filters, policies, systems
from deepksoc._atomic import atomic_write
from deepksoc.cli import design as design_cli
from deepksoc.cli import fit as fit_cli
from deepksoc.cli import search as search_cli
from deepksoc.cli import simulate as simulate_cli
from deepksoc.cli import train as train_cli
from deepksoc.config import compose, config_dir, container, plain

SEARCHES = ("affine", "mlp")
# the longest stretch of a search's episode; longer evaluations are searched on 300-step
# episodes after 50 steps of burn-in (the paper's 1000-step average cost is stationary)
MAX_EPISODE, BURN_IN, WINDOW = 300, 50, 50


# The paper's own data recipe is the authors' single 10,000-step trajectory, which the deep
# model's windows cannot split into training and validation trajectories: its models here are
# fitted on data=many, as in the deep-vs-DMD comparison (docs/deep-koopman.md).
TRAINING_DATA = {"paper": "many"}


def option(group: str, system: str, fallback: str) -> str:
    """The system's own option of a config group (``conf/<group>/<system>.yaml``) if it has one."""
    return system if (config_dir() / group / f"{system}.yaml").is_file() else fallback


def lifted(system_name: str, filt: str, out: Path, deep_epochs: int, n_traj: int | None) -> dict:
    """The DMD model file and the deep checkpoint of ``filt``'s CE data (made once)."""
    listing = out / "models.json"
    if listing.is_file():
        return json.loads(listing.read_text())
    data = TRAINING_DATA.get(system_name) or option("data", system_name, "many")
    sim_cfg = compose("simulate", [f"system={system_name}", f"data={data}", f"filter={filt}",
                                   *([f"data.n_traj={n_traj}"] if n_traj else [])])
    sim_cfg.out = str(datasets.default_path(system_name, sim_cfg.data, filters.resolve(filt)))
    data_path = Path(sim_cfg.out)
    if not data_path.is_file():
        simulate_cli.generate(sim_cfg)
    model_path, _ = fit_cli.fit(compose("fit", [f"system={system_name}", f"data_path={data_path}",
                                                f"out={out / 'dmd.pt'}", "overwrite=true",
                                                "model.ridge=1e-9"]))
    design_cli.design(compose("design", [f"system={system_name}", f"model_path={model_path}"]))
    trained = train_cli.train(compose("train", [
        f"system={system_name}", f"data={data}", f"train.data_path={data_path}", f"filter={filt}",
        f"trainer.max_epochs={deep_epochs}", "trainer.enable_progress_bar=false"]),
        run_dir=out / "deep")
    paths = {"dmd": str(model_path), "deep": str(trained["best"]), "data": str(data_path)}
    atomic_write(listing, lambda fh: fh.write(json.dumps(paths, indent=1)), "w")
    return paths


def searched(system_name: str, filt: str, kind: str, e, out: Path, epochs: int) -> Path:
    """best.ckpt of the ``kind`` policy search with ``filt`` (made once)."""
    run_dir = out / f"search_{kind}"
    done = run_dir / "done.json"
    if done.is_file():
        return Path(json.loads(done.read_text())["best"])
    horizon = int(e.horizon)
    episode = min(horizon, MAX_EPISODE)
    burn_in = BURN_IN if horizon > MAX_EPISODE else 0
    last = run_dir / "checkpoints" / "last.ckpt"
    result = search_cli.search_run(compose("search", [
        f"system={system_name}", f"filter={filt}", f"policy={kind}", f"search.x0={e.x0.value}",
        f"search.episode={episode}", f"search.window={min(WINDOW, episode)}",
        f"search.burn_in={burn_in}", f"search.val_horizon={horizon}",
        f"trainer.max_epochs={epochs}", "trainer.enable_progress_bar=false",
        *([f"search.resume={last}"] if last.is_file() else [])]), run_dir=run_dir)
    atomic_write(done, lambda fh: fh.write(json.dumps({"best": str(result["best"]),
                                                        "best_cost": result["best_cost"],
                                                        "start_cost": result["start_cost"],
                                                        "seconds": result["seconds"]})), "w")
    return result["best"]


def controllers(name: str, system, filt, e, out: Path, args, chosen: dict) -> dict:
    """CE-LQR, SOC-LQR (DMD, deep: w tuned), policy search (affine, MLP) and full information
    for ``filt`` on ``system``, every model and search made once under ``out``; the tuning
    goes into ``chosen[(filter, kind)]``. ``args``: this script's options."""
    Q, R = plain(e.Q), plain(e.R)
    K = design.ce_gain(system, Q, R).K
    design_cfg = container(compose("design", ["model_path=unused"]).design)
    files = lifted(name, filt.name, out, args.deep_epochs, args.n_traj)
    pols = {"ce_lqr": policies.CELQR(K, Q, R)}
    for kind in ("dmd", "deep"):
        model = policies.load(files[kind], system=system).model
        w, medians = evaluate.tune_weight(system, filt, model, design_cfg, e,
                                          n_seeds=args.val_seeds, horizon=int(e.horizon),
                                          grid=args.weights)
        chosen[(filt.name, kind)] = (w, medians)
        pols[f"soc_lqr_{kind}"] = policies.soc_lqr(model, {**design_cfg, "uncertainty_weight": w})
    for kind in SEARCHES:
        pols[f"search_{kind}"] = policies.load(
            searched(name, filt.name, kind, e, out, args.search_epochs), system=system)
    pols["full_information"] = policies.FullInformationLQR(K, Q, R)
    return pols


def arguments(ap: argparse.ArgumentParser) -> None:
    """The options of the models, tunings and searches (shared with compare_controllers)."""
    ap.add_argument("--val-seeds", type=int, default=50)
    ap.add_argument("--weights", type=float, nargs="+", default=list(evaluate.tuning.WEIGHTS))
    ap.add_argument("--deep-epochs", type=int, default=10)
    ap.add_argument("--search-epochs", type=int, default=20)
    ap.add_argument("--n-traj", type=int, default=None,
                    help="CE trajectories of the training data (default: data=many's)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", required=True, choices=systems.available())
    ap.add_argument("--filters", nargs="+", default=["ekf", "ukf"])
    ap.add_argument("--seeds", type=int, default=200)
    ap.add_argument("--particles", type=int, default=None,
                    help="particles of the posterior yardstick (default: eval.particles)")
    ap.add_argument("--out", type=Path, default=None)
    arguments(ap)
    args = ap.parse_args()
    name = args.system
    out_root = args.out or Path("outputs/compare") / name
    cfg = compose("evaluate", [f"system={name}", f"eval={option('eval', name, 'default')}"])
    e, system = cfg.eval, systems.from_config(cfg.system)
    settings = {**evaluate.run_settings(e), "posterior": "pf"}
    if args.particles is not None:
        settings["particles"] = args.particles
    evaluations, chosen, timings = {}, {}, {}
    for filt_name in args.filters:
        filt = filters.resolve(filt_name, system)
        out = out_root / filt_name
        start = time.perf_counter()
        pols = controllers(name, system, filt, e, out, args, chosen)
        timings[filt_name] = time.perf_counter() - start
        ev = evaluate.evaluate(system, pols, n_seeds=args.seeds, horizon=int(e.horizon),
                               seed=int(e.seed), filter=filt, **settings)
        evaluate.write_results(ev, out, title=f"{name}, {filters.describe(filt)}")
        evaluations[filt_name] = ev
        print(f"{filters.describe(filt)}: models and searches {timings[filt_name]:.0f} s "
              f"(reused where done), evaluated in {time.perf_counter() - start - timings[filt_name]:.0f} s",
              flush=True)
    report(args, e, settings, evaluations, chosen)


def report(args, e, settings, evaluations, chosen) -> None:
    print(f"\n## {args.system}: uncertainty weight w, tuned on validation seeds "
          f"{evaluate.tuning.VALIDATION_SEED}.. ({args.val_seeds} seeds x {e.horizon} steps): "
          f"median realised cost\n")
    print(evaluate.tuning.weight_table(chosen, args.weights))
    print(f"\n## {args.system}: {args.seeds} seeds x {e.horizon} steps (seeds {e.seed}.., true x0 "
          f"{e.x0.value}), particle filter with {settings['particles']} particles; median "
          f"[95% BCa interval]\n")
    print(evaluate.comparison_table(evaluations))
    print("\n## The tail of the realised cost (what a median hides: the search minimises the mean)\n")
    print("| filter | policy | median | mean | 90% quantile | 99% quantile | max |\n"
          "|---|---|---:|---:|---:|---:|---:|")
    for filt, ev in evaluations.items():
        for p in ev.policies:
            c = _costs(ev, p)
            q = np.quantile(c, [0.5, 0.9, 0.99])
            print(f"| {filters.resolve(filt).label} | {p} | {q[0]:.3g} | {np.mean(c):.3g} | "
                  f"{q[1]:.3g} | {q[2]:.3g} | {np.max(c):.3g} |")
    print("\n## Paired per seed (common random numbers), realised cost\n")
    print("| filter | comparison | median difference [95%] | first lower on |\n|---|---|---|---:|")
    ceilings = {filt: ceiling_of(ev) for filt, ev in evaluations.items()}
    for filt, ev in evaluations.items():
        label, top = filters.resolve(filt).label, ceilings[filt]
        pairs = [("soc_lqr_deep", "soc_lqr_dmd")] + [
            (p, top) for p in ev.policies if p not in (top, "full_information")]
        for a, b in pairs:
            d = evaluate.paired(ev, a, b)
            print(f"| {label} | {a} − {b} | {d['median']:+.3g} [{d['low']:+.3g}, {d['high']:+.3g}] "
                  f"| {d['fraction_lower']:.0%} |")
    print("\n## Distance to the ceiling: realised cost over the ceiling's (the search policy with the "
          "lower mean, the search's objective), of the medians and of the means\n")
    names = next(iter(evaluations.values())).policies
    print("| filter | ceiling | statistic | " + " | ".join(names) + " |")
    print("|---|---|---|" + "---:|" * len(names))
    for filt, ev in evaluations.items():
        top = ceilings[filt]
        for stat, fn in (("median", np.median), ("mean", np.mean)):
            vals = {p: float(fn(_costs(ev, p))) for p in ev.policies}
            print(f"| {filters.resolve(filt).label} | {top} | {stat} | "
                  + " | ".join(f"{vals[p] / vals[top]:.3g}" for p in names) + " |")


def _costs(ev, policy) -> np.ndarray:
    """Realised costs per seed, a diverged seed as +inf (the worst), not left out."""
    c = ev.column(policy, "realised_cost")
    return np.where(np.isfinite(c), c, np.inf)


def ceiling_of(ev) -> str:
    """The search policy with the lower mean realised cost (what the search minimises)."""
    return min((f"search_{k}" for k in SEARCHES), key=lambda p: float(np.mean(_costs(ev, p))))


if __name__ == "__main__":
    main()
