"""``python -m deepksoc.design``: read a lifted model, design K_Ψ under the cost, write it beside
(:func:`deepksoc.pipeline.steps.design_gain`)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from deepksoc.cli import _entry as entry
from deepksoc.pipeline import steps

# what Ctrl-C leaves, said in one line ({run_dir}: the run's folder)
ON_CTRL_C = ("no gain was written (a gain file is written whole or not at all); the same "
             "command starts again")


@hydra.main(version_base="1.3", config_path=entry.config_path("deepksoc.design"),
            config_name="design")
@entry.task("deepksoc.design", interrupted=ON_CTRL_C)
def hydra_main(cfg: DictConfig) -> None:
    out, result = steps.design_gain(cfg)
    r = result.report
    readout = r.get("readout", "lqr")
    if result.schedule is not None:
        print(f"{readout}: {result.schedule.shape[0]} gains K_0..K_T-1, max |K| "
              f"{r['gain_max_abs']:.3g}; wrote {out}")
        return
    frozen = " (at the frozen point: the online read-out's fallback)" if readout != "lqr" else ""
    print(f"{readout}: K_Ψ = {result.K.numpy().round(4).tolist()}{frozen}")
    print(f"checks: Riccati residual {r['riccati_residual']:.2e}, closed-loop spectral radius "
          f"{r['spectral_radius']:.4f} ({r['method']}); wrote {out}")


def main() -> None:
    """The command line (``python -m deepksoc.design``, ``deepksoc-design``)."""
    entry.run(hydra_main, "design")
