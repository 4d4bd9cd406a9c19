"""``python -m deepksoc.design``: read a lifted model, design K_Ψ under the cost, write it beside
(:func:`deepksoc.pipeline.steps.design_gain`)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from deepksoc.cli import _entry as entry
from deepksoc.config import config_dir
from deepksoc.pipeline import steps


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="design")
@entry.task("deepksoc.design")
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
