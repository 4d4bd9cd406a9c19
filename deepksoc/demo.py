"""``make demo``: the paper's whole method on its example (§IV), end to end.

simulate (CE-mode training data, Fig. 1) -> fit linear DMD (eq. 19) -> design the
LQR gain K_Ψ (paper weighting Q**, §III-D) -> closed-loop Monte Carlo (Fig. 2) of
CE-LQR, SOC-LQR (DMD) and the full-information floor; prints the table and where
the figures are; then trains the deep Koopman model on the same data (``demo.deep_epochs``,
0 to skip; about 2.5 minutes at the default 20 on a 2-core CPU) and adds SOC-LQR (deep) to
the table. ``python -m deepksoc.demo demo.n_seeds=20 demo.deep_epochs=0`` for a quick run.
"""

from __future__ import annotations

import sys
from pathlib import Path

from hydra import compose, initialize_config_dir

from deepksoc import evaluate
from deepksoc.cli import design as design_cli
from deepksoc.cli import evaluate as evaluate_cli
from deepksoc.cli import fit as fit_cli
from deepksoc.cli import simulate as simulate_cli
from deepksoc.cli import train as train_cli
from deepksoc.config import config_dir
from deepksoc.errors import ConfigError

DEFAULTS = {"n_seeds": 200, "horizon": 1000, "out_dir": "outputs/demo", "data_dir": "data",
            "weighting": "paper", "deep_epochs": 20}


def main(argv: list[str] | None = None) -> dict:
    args = list(sys.argv[1:] if argv is None else argv)
    opts = dict(DEFAULTS)
    for a in args:
        key, _, value = a.partition("=")
        key = key.removeprefix("demo.")
        if key not in opts or not value:
            raise ConfigError(f"demo: unknown option {a!r}; options: "
                              + ", ".join(f"demo.{k}=..." for k in opts))
        try:
            opts[key] = type(DEFAULTS[key])(value)
        except ValueError as exc:
            raise ConfigError(f"demo.{key}: {value!r} is not a {type(DEFAULTS[key]).__name__}") from exc
    data_dir = Path(opts["data_dir"])
    out_dir = Path(opts["out_dir"])
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        sim_cfg = compose(config_name="simulate", overrides=[
            "data=paper", f"out={data_dir / 'paper_paper_N1_T10000_seed0.npz'}"])
        print("== 1/4 CE-mode training data (Fig. 1): python -m deepksoc.simulate data=paper")
        data_path, ds = simulate_cli.generate(sim_cfg)
        print(ds.summary())
        print(f"wrote {data_path}\n")

        print("== 2/4 linear DMD, Ψ = [η; 1] (eq. 19): python -m deepksoc.fit")
        fit_cfg = compose(config_name="fit", overrides=[
            f"data_path={data_path}", f"out={data_dir / 'models' / 'dmd-paper.pt'}"])
        model_path, model = fit_cli.fit(fit_cfg)
        print(f"lifted dimension {model.lifted_dim}; wrote {model_path}\n")

        print(f"== 3/4 LQR design, {opts['weighting']} weighting: python -m deepksoc.design")
        des_cfg = compose(config_name="design", overrides=[
            f"model_path={model_path}", f"design={opts['weighting']}"])
        gain_path, result = design_cli.design(des_cfg)
        r = result.report
        print(f"Riccati residual {r['riccati_residual']:.1e}, closed-loop spectral radius "
              f"{r['spectral_radius']:.4f}; wrote {gain_path}\n")

        models_override = [f"+eval.models.soc_lqr_dmd={model_path}"]
        if opts["deep_epochs"] > 0:
            print(f"== deep Koopman, {opts['deep_epochs']} epochs on the same data: "
                  f"python -m deepksoc.train data=paper train.segment=100")
            train_cfg = compose(config_name="train", overrides=[
                "data=paper", "train.segment=100", f"train.data_path={data_path}",
                f"trainer.max_epochs={opts['deep_epochs']}", "trainer.enable_progress_bar=false",
                f"design={opts['weighting']}"])
            trained = train_cli.train(train_cfg, run_dir=out_dir / "deep")
            print(f"best checkpoint {trained['best']} (val multi-step error "
                  f"{trained['metrics']['val_multistep']:.4g}, {trained['metrics']['train_seconds']} s)\n")
            models_override.append(f"+eval.models.soc_lqr_deep={trained['best']}")

        print(f"== 4/4 closed loop: {opts['n_seeds']} seeds x {opts['horizon']} steps, real plant "
              f"+ real eKF: python -m deepksoc.evaluate")
        ev_cfg = compose(config_name="evaluate", overrides=[
            *models_override, f"eval.n_seeds={opts['n_seeds']}",
            f"eval.horizon={opts['horizon']}", "eval.progress=false"])
        ev, paths = evaluate_cli.run(ev_cfg, out_dir=out_dir)
    print(evaluate.summary_table(ev, ["realised_cost", "wide_sense_cost", "reference_cost",
                                      "estimation_error_per_entry", "frac_observable"]))
    print("\nrealised_cost is xᵀQx + uᵀRu on the TRUE state; full_information is the floor.")
    print("\n".join(f"{k}: {v}" for k, v in paths.items()))
    return {"evaluation": ev, "paths": paths}


if __name__ == "__main__":
    main()
