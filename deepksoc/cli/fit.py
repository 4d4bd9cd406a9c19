"""``python -m deepksoc.fit``: fit a DMD lifted model to a dataset on disk and save it."""

from __future__ import annotations

import functools
from pathlib import Path

import hydra
from omegaconf import DictConfig

from deepksoc import data as datasets
from deepksoc import models, schemas
from deepksoc.config import config_dir, instantiate, require_complete
from deepksoc.errors import ConfigError


def default_model_path(data_path, kind: str) -> Path:
    p = Path(data_path)
    return p.parent / "models" / f"{kind}-{p.stem}.pt"


def fit(cfg: DictConfig) -> tuple[Path, models.LiftedModel]:
    require_complete(cfg, "deepksoc.fit")
    fit_model = instantiate(cfg.model, "model")
    if not (isinstance(fit_model, functools.partial) and fit_model.func is models.fit_dmd):
        raise ConfigError(f"model: python -m deepksoc.fit fits closed-form models (model=dmd), "
                          f"got {cfg.model._target_}; the deep model is trained by "
                          f"python -m deepksoc.train")
    ds = datasets.load(cfg.data_path)
    model = fit_model(ds.eta, ds.u)
    out = Path(cfg.out) if cfg.out else default_model_path(cfg.data_path, model.kind)
    meta = {"dataset": str(cfg.data_path), "dataset_sha256": ds.meta.get("sha256", {}),
            "system": ds.meta.get("system", {})}
    models.save_model(model, out, meta)
    return out, model


schemas.register()


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="fit")
def main(cfg: DictConfig) -> None:
    out, model = fit(cfg)
    print(f"fitted {model.kind}: lifted dimension {model.lifted_dim}; wrote {out}")
