"""``python -m deepksoc.design``: read a lifted model, design K_Ψ under a cost config, write it beside."""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

from deepksoc import design as design_lib
from deepksoc import models, schemas
from deepksoc.config import config_dir, container, require_complete


def design(cfg: DictConfig) -> tuple[Path, design_lib.LQRResult]:
    require_complete(cfg, "deepksoc.design")
    model = models.load_model(cfg.model_path)
    result = design_lib.from_config(model, cfg.design)
    out = Path(cfg.out) if cfg.out else models.gain_path_for(cfg.model_path)
    models.save_gain(out, result.K, result.report, container(cfg.design), cfg.model_path)
    return out, result


schemas.register()


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="design")
def main(cfg: DictConfig) -> None:
    out, result = design(cfg)
    r = result.report
    print(f"K_Ψ = {result.K.numpy().round(4).tolist()}")
    print(f"checks: Riccati residual {r['riccati_residual']:.2e}, closed-loop spectral radius "
          f"{r['spectral_radius']:.4f} ({r['method']}); wrote {out}")
