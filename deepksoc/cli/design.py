"""``python -m deepksoc.design``: read a lifted model, design K_Ψ under a cost config, write it beside."""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig

from deepksoc import design as design_lib
from deepksoc import models, schemas, systems
from deepksoc.cli import _entry as entry
from deepksoc.config import config_dir, container, require_complete

log = logging.getLogger("deepksoc.design")


def design(cfg: DictConfig) -> tuple[Path, design_lib.LQRResult]:
    require_complete(cfg, "deepksoc.design")
    system = systems.from_config(cfg.system)
    model = models.load_model(cfg.model_path)
    systems.check_recorded(models.recorded_system(model), system, f"model {cfg.model_path}",
                           allow=bool(cfg.allow_system_mismatch))
    result = design_lib.from_config(model, cfg.design)
    out = Path(cfg.out) if cfg.out else models.gain_path_for(cfg.model_path)
    models.save_gain(out, result.K, result.report, container(cfg.design), cfg.model_path)
    log.info("designed K_Ψ for %s (%s weighting, w = %g): Riccati residual %.1e, closed-loop "
             "spectral radius %.4f; wrote %s", cfg.model_path, cfg.design.weighting.value,
             cfg.design.uncertainty_weight, result.report["riccati_residual"],
             result.report["spectral_radius"], out)
    return out, result


schemas.register()


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="design")
@entry.task("deepksoc.design")
def hydra_main(cfg: DictConfig) -> None:
    out, result = design(cfg)
    r = result.report
    print(f"K_Ψ = {result.K.numpy().round(4).tolist()}")
    print(f"checks: Riccati residual {r['riccati_residual']:.2e}, closed-loop spectral radius "
          f"{r['spectral_radius']:.4f} ({r['method']}); wrote {out}")


def main() -> None:
    """The command line (``python -m deepksoc.design``, ``deepksoc-design``)."""
    entry.run(hydra_main)
