"""``make demo`` = ``python -m deepksoc.demo``: the paper's whole method on its example (§IV).

simulate (CE-mode training data, Fig. 1) -> fit linear DMD (eq. 19) -> design the LQR gain K_Ψ
(the cost ``demo.cost``, §III-D) -> train the deep Koopman model on the same data
(``demo.deep_epochs``, 0 to skip) -> closed-loop Monte Carlo (Fig. 2) of CE-LQR, SOC-LQR (DMD),
SOC-LQR (deep) and the full-information floor; the whole pipeline once per filter of
``demo.filters`` (eKF and UKF), each model fitted on the CE data of its own filter
(:func:`deepksoc.pipeline.method.lifted_models`); prints one table and where the files are.
Every step is composed from its own entry point's config, as its command line would be, and
cached: a second run reuses what the first made.
Settings: ``conf/demo.yaml``, e.g. ``python -m deepksoc.demo demo.n_seeds=20 demo.deep_epochs=0``.
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig

from deepksoc import evaluation
from deepksoc._atomic import atomic_write
from deepksoc.cli import _entry as entry
from deepksoc.config import dotted, group_options
from deepksoc.errors import ConfigError
from deepksoc.pipeline import method, steps
from deepksoc.pipeline.problem import Problem

TABLE = ["realised_cost", "wide_sense_cost", "design_objective", "reference_cost",
             "estimation_error_per_entry", "frac_observable"]


def run(cfg: DictConfig) -> dict:
    o = cfg.demo
    if not o.filters:
        raise ConfigError("demo.filters: empty; name at least one filter (ekf, ukf)")
    if o.cost not in group_options("cost"):
        raise ConfigError(f"demo.cost: no cost {o.cost!r}; choose one of "
                          f"{', '.join(group_options('cost'))}")
    evaluations, paths = {}, {}
    for filt in o.filters:
        evaluations[filt], paths[filt] = run_filter(o, filt, Path(o.out_dir) / filt)
    ev = next(iter(evaluations.values()))
    print(f"\n== the table: {len(ev.column(ev.policies[0], 'realised_cost'))} seeds x "
          f"{ev.horizon} steps, {evaluation.MEDIAN_INTERVAL}\n")
    print(evaluation.labelled_table(evaluations, lambda ev: evaluation.summary_table(ev, TABLE)))
    print("\n" + evaluation.labelled_table(evaluations, evaluation.consistency_table))
    print("\nrealised_cost is xᵀQx + uᵀRu on the TRUE state; full_information is the floor. "
          "Each SOC-LQR model was fitted on CE data of the filter of its row.")
    for filt, p in paths.items():
        print(f"{filt}: " + ", ".join(f"{k} {v}" for k, v in p.items()))
    return {"evaluations": evaluations, "paths": paths}


def run_filter(o, filt: str, out_dir: Path):
    """The pipeline with one filter: its CE data, DMD, design, deep model, closed loop."""
    problem = Problem.of(o.system, filter=filt, data=o.data, cost=o.cost)
    made = method.lifted_models(problem, out_dir, deep_epochs=o.deep_epochs,
                                data_dir=Path(o.data_dir), simulate=dotted(o.simulate),
                                train=dotted(o.train), say=print)
    evaluated = {"soc_lqr_dmd": str(made["dmd"])}
    if made["deep"] is not None:
        evaluated["soc_lqr_deep"] = str(made["deep"])
    n_seeds, horizon = o.n_seeds or problem.eval.n_seeds, o.horizon or problem.horizon
    print(f"== 4/4 closed loop: {n_seeds} seeds x {horizon} steps, real plant "
          f"+ real filter: python -m deepksoc.evaluate filter={filt}")
    ev, paths = steps.evaluate(problem.config("evaluate", {
        "eval.models": evaluated, "eval.n_seeds": n_seeds, "eval.horizon": horizon,
        "eval.progress": False, "eval.figures": bool(o.figures)}), out_dir, replace=True)
    # which model files this run evaluated: what scripts/compare_filters.py reads
    paths["models"] = atomic_write(out_dir / "models.json",
                                   lambda fh: fh.write(json.dumps(evaluated, indent=1)), "w")
    return ev, paths  # its table is printed once, with the other filters', by run()


# what Ctrl-C leaves, said in one line ({run_dir}: the run's folder)
ON_CTRL_C = ("every step it finished is kept: the same command reuses them and goes on")


@hydra.main(version_base="1.3", config_path=entry.config_path("deepksoc.demo"),
            config_name="demo")
@entry.task("deepksoc.demo", interrupted=ON_CTRL_C)
def hydra_main(cfg: DictConfig) -> None:
    run(cfg)


def main() -> None:
    """The command line (``python -m deepksoc.demo``, ``deepksoc-demo``)."""
    entry.run(hydra_main, "demo")
