"""``python -m deepksoc.fit``: fit a DMD lifted model to a dataset on disk and save it."""

from __future__ import annotations

import functools
import logging
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig

from deepksoc import data as datasets
from deepksoc import filters, models, schemas, systems
from deepksoc.cli import _entry as entry
from deepksoc.config import config_dir, container, instantiate, require_complete
from deepksoc.errors import ConfigError, ModelFileError

log = logging.getLogger("deepksoc.fit")


def model_tag(settings: dict) -> str:
    """What tells DMD models apart, for their file names: ``dmd`` for the paper's plain
    Ψ = [η; 1], then ``+<observable>`` for each extra one, ``-ridge<r>``, ``-noconst``, ``-unscaled``."""
    tag = "dmd" + "".join(f"+{o}" for o in settings["observables"])
    if settings["ridge"]:
        tag += f"-ridge{settings['ridge']:g}"
    if not settings["constant"]:
        tag += "-noconst"
    if not settings["scale"]:
        tag += "-unscaled"
    return tag


def default_model_path(data_path, tag: str) -> Path:
    p = Path(data_path)
    return p.parent / "models" / f"{tag}-{p.stem}.pt"


def _refuse_other_settings(out: Path, settings: dict, dataset: str) -> None:
    """An existing model file fitted with other settings or to other data is not replaced silently."""
    try:
        meta = models.load_model(out).meta
    except ModelFileError as exc:
        raise ConfigError(f"out={out}: exists and is no model file this step wrote ({exc}); "
                          f"choose another out= or set overwrite=true") from None
    before = (meta.get("fit"), meta.get("dataset"))
    if before != (settings, dataset):
        raise ConfigError(f"out={out}: holds a model fitted with {before[0]} to {before[1]}; this "
                          f"fit is {settings} to {dataset}. Choose another out= or set "
                          f"overwrite=true to replace it")


def fit(cfg: DictConfig) -> tuple[Path, models.LiftedModel]:
    require_complete(cfg, "deepksoc.fit")
    system = systems.from_config(cfg.system)
    fit_model = instantiate(cfg.model, "model")
    if not (isinstance(fit_model, functools.partial) and fit_model.func is models.fit_dmd):
        raise ConfigError(f"model: python -m deepksoc.fit fits closed-form models (model=dmd), "
                          f"got {cfg.model._target_}; the deep model is trained by "
                          f"python -m deepksoc.train")
    ds = datasets.load(cfg.data_path)
    systems.check_recorded(ds.meta.get("system"), system, f"dataset {cfg.data_path}",
                           allow=bool(cfg.allow_system_mismatch))
    filt = ds.filter  # the model is of the dataset's CE dynamics: it remembers their filter
    settings = {k: v for k, v in container(cfg.model).items() if not k.startswith("_")}
    out = Path(cfg.out) if cfg.out else default_model_path(cfg.data_path, model_tag(settings))
    if out.exists() and not cfg.overwrite:
        _refuse_other_settings(out, settings, str(cfg.data_path))
    start = time.perf_counter()
    model = fit_model(ds.eta, ds.u)
    log.info("fitted %s (%s) to %s (%s): %d trajectories x %d steps, lifted dimension %d, %.2f s",
             model.kind, model_tag(settings), cfg.data_path, filters.describe(filt), ds.n_traj,
             ds.horizon, model.lifted_dim, time.perf_counter() - start)
    meta = {"dataset": str(cfg.data_path), "dataset_sha256": ds.meta.get("sha256", {}),
            "system": system.params(), "filter": filt.params(), "fit": settings}
    models.save_model(model, out, meta)
    log.info("wrote %s", out)
    return out, model


schemas.register()


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="fit")
@entry.task("deepksoc.fit")
def hydra_main(cfg: DictConfig) -> None:
    out, model = fit(cfg)
    print(f"fitted {model.kind}: lifted dimension {model.lifted_dim}; wrote {out}")


def main() -> None:
    """The command line (``python -m deepksoc.fit``, ``deepksoc-fit``)."""
    entry.run(hydra_main)
