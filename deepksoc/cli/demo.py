"""``make demo`` = ``python -m deepksoc.demo``: the paper's whole method on its example (§IV).

simulate (CE-mode training data, Fig. 1) -> fit linear DMD (eq. 19) -> design the LQR gain K_Ψ
(paper weighting Q**, §III-D) -> train the deep Koopman model on the same data
(``demo.deep_epochs``, 0 to skip) -> closed-loop Monte Carlo (Fig. 2) of CE-LQR, SOC-LQR (DMD),
SOC-LQR (deep) and the full-information floor; the whole pipeline once per filter of
``demo.filters`` (eKF and UKF), each model fitted on the CE data of its own filter; prints one
table and where the files are.
Settings: ``conf/demo.yaml``, e.g. ``python -m deepksoc.demo demo.n_seeds=20 demo.deep_epochs=0``.
Each step is composed from its own entry point's config, as its command line would be.
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig

from deepksoc import data as datasets
from deepksoc import evaluate, filters, schemas
from deepksoc._atomic import atomic_write
from deepksoc.cli import _entry as entry
from deepksoc.cli import design as design_cli
from deepksoc.cli import evaluate as evaluate_cli
from deepksoc.cli import fit as fit_cli
from deepksoc.cli import simulate as simulate_cli
from deepksoc.cli import train as train_cli
from deepksoc.config import compose, config_dir
from deepksoc.errors import ConfigError

TABLE = ["realised_cost", "wide_sense_cost", "design_objective", "reference_cost",
         "estimation_error_per_entry", "frac_observable"]


def run(cfg: DictConfig) -> dict:
    o = cfg.demo
    if not o.filters:
        raise ConfigError("demo.filters: empty; name at least one filter (ekf, ukf)")
    out_dir = Path(o.out_dir)
    evaluations, paths = {}, {}
    for filt in o.filters:
        ev, paths[filt] = run_filter(o, filt, out_dir / filt)
        evaluations[filt] = ev
    print(f"\n== the table: {o.n_seeds} seeds x {o.horizon} steps, median [95% BCa interval]\n")
    print(combined(evaluations, lambda ev: evaluate.summary_table(ev, TABLE)))
    print("\n" + combined(evaluations, evaluate.consistency_table))
    print("\nrealised_cost is xᵀQx + uᵀRu on the TRUE state; full_information is the floor. "
          "Each SOC-LQR model was fitted on CE data of the filter of its row.")
    for filt, p in paths.items():
        print(f"{filt}: " + ", ".join(f"{k} {v}" for k, v in p.items()))
    return {"evaluations": evaluations, "paths": paths}


def run_filter(o, filt: str, out_dir: Path):
    """The pipeline with one filter: its CE data, DMD, design, deep model, closed loop."""
    data_dir = Path(o.data_dir)
    weighting = o.weighting.value
    label = filters.describe(filters.resolve(filt))
    sim_cfg = compose("simulate", ["data=paper", f"filter={filt}"])
    sim_cfg.out = str(data_dir / datasets.default_path(sim_cfg.system.name, sim_cfg.data,
                                                       filters.resolve(filt)).name)
    print(f"==== {label}\n== 1/4 CE-mode training data (Fig. 1): "
          f"python -m deepksoc.simulate data=paper filter={filt}")
    data_path, ds = simulate_cli.generate(sim_cfg)
    print(ds.summary())
    print(f"wrote {data_path}\n")

    print("== 2/4 linear DMD, Ψ = [η; 1] (eq. 19): python -m deepksoc.fit")
    fit_cfg = compose("fit", [f"data_path={data_path}"])  # the model's default name, as on the command line
    model_path, model = fit_cli.fit(fit_cfg)
    print(f"lifted dimension {model.lifted_dim}; wrote {model_path}\n")

    print(f"== 3/4 LQR design, {weighting} weighting: python -m deepksoc.design")
    gain_path, result = design_cli.design(compose("design", [f"model_path={model_path}",
                                                             f"design={weighting}"]))
    r = result.report
    print(f"Riccati residual {r['riccati_residual']:.1e}, closed-loop spectral radius "
          f"{r['spectral_radius']:.4f}; wrote {gain_path}\n")

    evaluated = {"soc_lqr_dmd": str(model_path)}
    if o.deep_epochs > 0:
        print(f"== deep Koopman, {o.deep_epochs} epochs on the same data: "
              f"python -m deepksoc.train data=paper datamodule.segment=100 filter={filt}")
        train_cfg = compose("train", [
            "data=paper", "datamodule.segment=100", f"train.data_path={data_path}",
            f"filter={filt}", f"trainer.max_epochs={o.deep_epochs}",
            "trainer.enable_progress_bar=false", f"design={weighting}"])
        trained = train_cli.train(train_cfg, run_dir=out_dir / "deep")
        print(f"best checkpoint {trained['best']} (val multi-step error "
              f"{trained['metrics']['val_multistep']:.4g}, {trained['metrics']['train_seconds']} s)\n")
        evaluated["soc_lqr_deep"] = str(trained["best"])

    print(f"== 4/4 closed loop: {o.n_seeds} seeds x {o.horizon} steps, real plant "
          f"+ real {label}: python -m deepksoc.evaluate filter={filt}")
    ev_cfg = compose("evaluate", [*(f"+eval.models.{k}={v}" for k, v in evaluated.items()),
                                  f"filter={filt}", f"eval.n_seeds={o.n_seeds}",
                                  f"eval.horizon={o.horizon}", "eval.progress=false"])
    ev, paths = evaluate_cli.run(ev_cfg, out_dir=out_dir)
    # which model files this run evaluated (a rerun's checkpoint is best-v1.ckpt, not best.ckpt):
    # what scripts/compare_filters.py reads
    paths["models"] = atomic_write(out_dir / "models.json",
                                   lambda fh: fh.write(json.dumps(evaluated, indent=1)), "w")
    print(evaluate.summary_table(ev, TABLE))
    print()
    return ev, paths


def combined(evaluations: dict, table) -> str:
    """``table(ev)`` (a markdown table, one row per policy) of every filter's evaluation under
    one header, the rows labelled 'policy (filter)'."""
    blocks = {filt: table(ev).splitlines() for filt, ev in evaluations.items()}
    rows = next(iter(blocks.values()))[:2]
    for filt, block in blocks.items():
        label = filters.resolve(filt).label
        rows += [line.replace(" |", f" ({label}) |", 1) for line in block[2:]]
    return "\n".join(rows)


schemas.register()


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="demo")
@entry.task("deepksoc.demo")
def hydra_main(cfg: DictConfig) -> None:
    run(cfg)


def main() -> None:
    """The command line (``python -m deepksoc.demo``, ``deepksoc-demo``)."""
    entry.run(hydra_main)
