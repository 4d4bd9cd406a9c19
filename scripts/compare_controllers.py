"""Controllers compared: every system × controller × filter in one table, and cost against compute.

For each system (paper, light-dark, unknown gain) and filter (eKF, UKF) this runs

1. the controllers of ``scripts/compare_systems.py`` (CE-LQR, SOC-LQR with DMD and deep
   models, w tuned; policy search affine and MLP; full information), their models and
   searches made once under ``outputs/compare/<system>/<filter>`` (shared with that script),
   evaluated on ``--seeds`` seeds × the system's evaluation horizon (``conf/eval/<system>``),
   with the bootstrap particle filter beside the policy's filter;
2. the belief-space MPC (``conf/policy/mpc/default.yaml``, overrides from ``--mpc``) with
   CE-LQR and SOC-LQR (DMD) beside it on ``--mpc-seeds`` seeds × ``--mpc-steps`` steps (MPC
   costs seconds per step: fewer of both; the table says how many), for the paired differences.

Every policy's online compute is its wall time per step per trajectory (median over steps) on
this machine, beside the other policies of the same run. It prints one table (medians with 95%
intervals), the paired MPC differences, and writes the plot of realised cost against online
compute (``--plot``). Each evaluation is kept under ``--out``/<system>/<filter>/; a rerun reuses
the finished ones, so a killed comparison picks up where it stopped.

    python scripts/compare_controllers.py [--systems paper light_dark unknown_gain]
        [--seeds 200] [--mpc-seeds 20] [--mpc-steps 200] [--mpc mpc.horizon=10 ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import compare_systems  # noqa: E402 (the scripts folder is not a package)

from deepksoc import evaluate, filters, systems  # noqa: E402
from deepksoc import mpc as mpc_policy  # noqa: E402
from deepksoc._atomic import atomic_write  # noqa: E402
from deepksoc.config import compose, plain  # noqa: E402
from deepksoc.evaluate.monte_carlo import Evaluation  # noqa: E402

SYSTEMS = ("paper", "light_dark", "unknown_gain")
COLUMNS = ("realised_cost", "wide_sense_cost", "estimation_error", "posterior_error",
           "frac_observable", "online_compute")
# the policies run beside the MPC on its seeds, for the paired differences
BESIDE_MPC = ("ce_lqr", "soc_lqr_dmd")


def cached_evaluation(path: Path, run) -> Evaluation:
    """The evaluation stored at ``path`` (JSON), or ``run()``'s, stored there atomically."""
    if path.is_file():
        blob = json.loads(path.read_text())
        return Evaluation(rows=blob["rows"], diverged=blob["diverged"],
                          state_dim=blob["state_dim"], output_dim=blob["output_dim"],
                          horizon=blob["horizon"], filter=blob["filter"])
    ev = run()
    blob = {"rows": ev.rows, "diverged": ev.diverged, "state_dim": ev.state_dim,
            "output_dim": ev.output_dim, "horizon": ev.horizon, "filter": ev.filter}
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: fh.write(json.dumps(blob)), "w")
    return ev


def build_mpc(system, filt, e, overrides):
    cfg = compose("evaluate", [f"system={system.name}", *overrides])
    return mpc_policy.from_config(cfg.mpc, system, filt, plain(e.Q), plain(e.R))


def run_system(name: str, args) -> dict:
    """{filter: (full evaluation, MPC evaluation)} for system ``name``."""
    cfg = compose("evaluate", [f"system={name}",
                               f"eval={compare_systems.option('eval', name, 'default')}"])
    e, system = cfg.eval, systems.from_config(cfg.system)
    settings = {**evaluate.run_settings(e), "posterior": "pf"}
    if args.particles is not None:
        settings["particles"] = args.particles
    out = {}
    for filt_name in args.filters:
        filt = filters.resolve(filt_name, system)
        here = args.out / name / filt_name
        start = time.perf_counter()
        pols = compare_systems.controllers(name, system, filt, e, Path("outputs/compare") / name
                                           / filt_name, args, {})
        full = cached_evaluation(here / "controllers.json", lambda: evaluate.evaluate(
            system, pols, n_seeds=args.seeds, horizon=int(e.horizon), seed=int(e.seed),
            filter=filt, **settings))
        mpc_steps = min(args.mpc_steps, int(e.horizon))
        beside = {k: pols[k] for k in BESIDE_MPC}
        mpc = cached_evaluation(here / "mpc.json", lambda: evaluate.evaluate(
            system, {**beside, "mpc": build_mpc(system, filt, e, args.mpc)},
            n_seeds=args.mpc_seeds, horizon=mpc_steps, seed=int(e.seed), filter=filt,
            progress=True, **settings))
        print(f"{name}, {filters.describe(filt)}: {time.perf_counter() - start:.0f} s "
              f"(reused where done)", flush=True)
        out[filt_name] = (full, mpc)
    return out


def _cell(ev: Evaluation, policy: str, metric: str) -> str:
    med, lo, hi = evaluate.bootstrap_median(ev.column(policy, metric))
    if not np.isfinite(med):
        return "–"
    if metric == "online_compute":
        return f"{med:.2g}"
    return f"{med:.3g}" if lo == hi == med else f"{med:.3g} [{lo:.3g}, {hi:.3g}]"


def _nees(ev: Evaluation, policy: str) -> str:
    v = ev.column(policy, "nees")
    v = v[np.isfinite(v)]
    if not v.size:
        return "–"
    lo, hi = evaluate.chi2_band(ev.state_dim, v.size * ev.horizon)
    mean = float(v.mean())
    return f"{mean:.3g} ({'inside' if lo <= mean <= hi else 'outside'})"


def _rows(full: Evaluation, mpc: Evaluation) -> list[tuple[Evaluation, str, str]]:
    """(evaluation, policy, label): every controller on the full run, then the MPC with the
    policies beside it on its own (fewer) seeds and steps."""
    return ([(full, p, p) for p in full.policies]
            + [(mpc, p, f"{p} (MPC's seeds)") for p in BESIDE_MPC] + [(mpc, "mpc", "mpc")])


def table(results: dict) -> str:
    lines = ["| system | filter | policy | seeds × steps | " + " | ".join(COLUMNS)
             + " | mean realised_cost | mean NEES (95% band) | diverged |",
             "|---|---|---|---|" + "---|" * (len(COLUMNS) + 3)]
    for name, per_filter in results.items():
        for filt_name, (full, mpc) in per_filter.items():
            label = filters.resolve(filt_name).label
            for ev, p, shown in _rows(full, mpc):
                costs = ev.column(p, "realised_cost")
                n = len(costs)
                cells = [_cell(ev, p, m) for m in COLUMNS]
                mean = float(np.mean(np.where(np.isfinite(costs), costs, np.inf)))
                lines.append(f"| {name} | {label} | {shown} | {n} × {ev.horizon} | "
                             + " | ".join(cells) + f" | {mean:.3g} | {_nees(ev, p)} | "
                             f"{len(ev.diverged.get(p, []))}/{n} |")
    return "\n".join(lines)


def paired_table(results: dict) -> str:
    lines = ["| system | filter | MPC − | median difference of realised cost [95%] | MPC lower on "
             "| MPC wide-sense cost − | median difference [95%] |", "|---|---|---|---|---:|---|---|"]
    for name, per_filter in results.items():
        for filt_name, (_, mpc) in per_filter.items():
            for other in BESIDE_MPC:
                d = evaluate.paired(mpc, "mpc", other)
                w = evaluate.paired(mpc, "mpc", other, "wide_sense_cost")
                lines.append(f"| {name} | {filters.resolve(filt_name).label} | {other} | "
                             f"{d['median']:+.3g} [{d['low']:+.3g}, {d['high']:+.3g}] | "
                             f"{d['fraction_lower']:.0%} | {other} | "
                             f"{w['median']:+.3g} [{w['low']:+.3g}, {w['high']:+.3g}] |")
    return "\n".join(lines)


def plot(results: dict, path: Path) -> None:
    """Realised cost (median) against online compute, one panel per system, one point per
    (controller, filter): filled on the full run, hollow on the MPC's run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(4.5 * len(results) + 2.5, 4), squeeze=False)
    markers = {"ekf": "o", "ukf": "s"}
    for ax, (name, per_filter) in zip(axes[0], results.items()):
        for filt_name, (full, mpc) in per_filter.items():
            colours = {p: f"C{i}" for i, p in enumerate([*full.policies, "mpc"])}
            for ev, p, shown in _rows(full, mpc):
                cost = evaluate.bootstrap_median(ev.column(p, "realised_cost"))[0]
                compute = evaluate.bootstrap_median(ev.column(p, "online_compute"))[0]
                if not (np.isfinite(cost) and np.isfinite(compute)):
                    continue
                # hollow: the MPC's run (its fewer seeds and steps), filled: the full run
                hollow = ev is mpc
                ax.scatter(compute, cost, marker=markers.get(filt_name, "^"),
                           facecolors="none" if hollow else colours[p], edgecolors=colours[p],
                           label=f"{shown} ({filters.resolve(filt_name).label})")
        ax.set_xscale("log")
        ax.set_xlabel("online compute per step per trajectory (s)")
        ax.set_ylabel("realised cost (median)")
        ax.set_title(name)
    handles, labels = axes[0, -1].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=6, loc="center right")
    fig.tight_layout(rect=(0, 0, 1 - 2.4 / fig.get_figwidth(), 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: fig.savefig(fh, dpi=110, format="png"))
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=systems.available())
    ap.add_argument("--filters", nargs="+", default=["ekf", "ukf"])
    ap.add_argument("--seeds", type=int, default=200)
    ap.add_argument("--mpc-seeds", type=int, default=20)
    ap.add_argument("--mpc-steps", type=int, default=200,
                    help="MPC closed-loop steps (at most the system's evaluation horizon)")
    ap.add_argument("--mpc", nargs="*", default=[], metavar="KEY=VALUE",
                    help="overrides of the MPC's config, e.g. mpc.horizon=10")
    ap.add_argument("--particles", type=int, default=None,
                    help="particles of the posterior yardstick (default: eval.particles)")
    ap.add_argument("--out", type=Path, default=Path("outputs/controllers"))
    ap.add_argument("--plot", type=Path, default=Path("docs/controllers.png"))
    compare_systems.arguments(ap)
    args = ap.parse_args()
    results = {name: run_system(name, args) for name in args.systems}
    mpc_cfg = compose("evaluate", list(args.mpc)).mpc
    print(f"\n## Controllers compared (MPC: horizon {mpc_cfg.horizon}, {mpc_cfg.iterations} "
          f"iterations, terminal {getattr(mpc_cfg.terminal, 'value', mpc_cfg.terminal)}, w "
          f"{mpc_cfg.uncertainty_weight}); median "
          f"[95% BCa interval]; online compute in seconds per step per trajectory\n")
    print(table(results))
    print("\n## Paired per seed on the MPC's seeds (common random numbers)\n")
    print(paired_table(results))
    plot(results, args.plot)
    print(f"\nplot: {args.plot}")


if __name__ == "__main__":
    main()
