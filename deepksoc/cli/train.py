"""``python -m deepksoc.train``: train the deep Koopman model, checkpoint it, design K_Ψ on the best.

Every component is built from its config group by ``_target_``: the model (``model/``, with its
optimiser and scheduler as partials), the windows (``datamodule/``), the trainer
(``trainer/``), the logger (``logger/``) and the callbacks (``callbacks/``). Each run's folder
(Hydra's) holds its config (.hydra/), checkpoints/ (best.ckpt, last.ckpt), the TensorBoard logs
(tb/), and best.gain.pt beside best.ckpt.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from omegaconf import DictConfig, OmegaConf

from deepksoc import data as datasets
from deepksoc import design, filters, info_state, models, schemas, systems
from deepksoc.cli import _entry as entry
from deepksoc.cli import simulate as simulate_cli
from deepksoc.config import config_dir, container, instantiate, require_complete
from deepksoc.data.windows import WindowDataModule
from deepksoc.errors import ConfigError

log = logging.getLogger("deepksoc.train")

DOUBLE_PRECISION = ("64-true", "64")  # Lightning's spellings of float64
HALF_PRECISION = ("16-true", "bf16-true")  # ("16" and "bf16" mean the mixed settings)
# OmegaConf checks Enums by name, and Lightning's spellings ("32-true") are no names: the
# precision is checked here, before anything is built
PRECISIONS = ("64-true", "64", "32-true", "32", "16-mixed", "bf16-mixed", "16", "bf16",
              *HALF_PRECISION)


def dataset_path(cfg: DictConfig) -> Path:
    """``train.data_path`` if given, else the configured dataset, generated once and reused."""
    if cfg.train.data_path:
        return Path(cfg.train.data_path)
    d = cfg.data
    path = datasets.default_path(cfg.system.name, d, filters.resolve(cfg.filter))
    if path.is_file():
        log.info("data: %s (the data group's dataset, generated before)", path)
        return path
    log.info("data: generating %s (data=%s: %d trajectories x %d steps, once; later runs "
             "reuse it)", path, d.name, d.n_traj, d.horizon)
    sim_cfg = OmegaConf.create({"system": cfg.system, "filter": cfg.filter, "data": d,
                                "out": str(path), "compile": None})
    simulate_cli.generate(sim_cfg)
    return path


def check_precision(cfg: DictConfig) -> str:
    precision = str(cfg.trainer.precision)
    if precision in HALF_PRECISION:
        raise ConfigError(f"trainer.precision={precision} keeps A and B in half precision, which "
                          f"the stabilisability loss (Riccati solves, eigenvalues) cannot use; "
                          f"use 64-true, 32-true or a mixed setting (16-mixed, bf16-mixed)")
    if precision not in PRECISIONS:
        raise ConfigError(f"trainer.precision={precision}: not a Lightning precision; choose "
                          f"from {', '.join(p for p in PRECISIONS if p not in HALF_PRECISION)}")
    return precision


def build_module(cfg: DictConfig, system, filt, dm: WindowDataModule):
    """The KoopmanModule of ``cfg.model`` for this plant and these data's η statistics."""
    from deepksoc.models.lightning_module import KoopmanModule

    # _convert_: plain lists in the hyper-parameters, which the checkpoint stores (weights_only)
    module = instantiate(cfg.model, "model", _convert_="all", state_dim=system.state_dim,
                         input_dim=system.input_dim, eta_mean=dm.eta_mean.tolist(),
                         eta_std=dm.eta_std.tolist(), system=system.params(),
                         filter=filt.params())
    if not isinstance(module, KoopmanModule):
        raise ConfigError(f"model: python -m deepksoc.train trains a KoopmanModule, "
                          f"{cfg.model._target_} built a {type(module).__name__}")
    if cfg.train.init_from_dmd:
        # the plain Ψ = [η; 1] fit whatever model/dmd.yaml says (init_from_dmd copies that
        # block); a tiny ridge keeps it well posed on any set of windows
        dmd = models.fit_dmd(dm.train_eta, dm.train_u, observables=[], constant=True,
                             ridge=1e-9, scale=True)
        module.model.init_from_dmd(dmd)
    return module


def build_callbacks(cfg: DictConfig, ckpt_dir: Path) -> dict:
    out = {}
    for name, node in (cfg.callbacks or {}).items():
        extra = {}
        if node.get("_target_", "").endswith("ModelCheckpoint") and node.get("dirpath") is None:
            extra["dirpath"] = str(ckpt_dir)
        out[name] = instantiate(node, f"callbacks.{name}", **extra)
    return out


def train(cfg: DictConfig, run_dir: str | Path | None = None) -> dict:
    """Fit, checkpoint, design. Returns metrics and paths (tests call this directly)."""
    import lightning as L

    from deepksoc.models.lightning_module import AtomicCheckpointIO

    require_complete(cfg, "deepksoc.train")
    precision = check_precision(cfg)
    run_dir = Path(run_dir or HydraConfig.get().runtime.output_dir)
    system = systems.from_config(cfg.system)
    L.seed_everything(int(cfg.train.seed), workers=True)
    path = dataset_path(cfg)
    dm = instantiate(cfg.datamodule, "datamodule", path=str(path))
    dm.setup("fit")
    d = info_state.eta_dim(system.state_dim)
    if dm.train_eta.shape[-1] != d:
        raise ConfigError(f"dataset {path} has η of dimension {dm.train_eta.shape[-1]}, system "
                          f"'{system.name}' needs {d}")
    systems.check_recorded(dm.meta.get("system"), system, f"dataset {path}",
                           allow=bool(cfg.allow_system_mismatch))
    # the model learns the CE dynamics of its data's filter; a filter= that differs is a mistake
    filt = filters.resolve(cfg.filter, system)
    filters.check_recorded(filters.from_record(dm.meta.get("filter")), filt, f"dataset {path}")
    module = build_module(cfg, system, filt, dm)
    if precision not in DOUBLE_PRECISION:
        # Lightning itself converts the module for 64-true; 32-true and the mixed settings
        # expect float32 parameters. The saved model is read back in float64 for the design
        # either way.
        module.float()
    ckpt_dir = run_dir / "checkpoints"
    callbacks = build_callbacks(cfg, ckpt_dir)
    checkpoint = next((c for c in callbacks.values() if isinstance(c, ModelCheckpoint)), None)
    if checkpoint is None:
        raise ConfigError("callbacks: no ModelCheckpoint configured; training would keep no "
                          "best.ckpt for the design step (callbacks=default has one)")
    logger = instantiate(cfg.logger, "logger",
                         **({"save_dir": str(run_dir)} if cfg.logger.get("save_dir") is None else {}))
    report = FinalReport(cfg, checkpoint, ckpt_dir)
    progress = cfg.trainer.enable_progress_bar
    trainer = instantiate(cfg.trainer, "trainer", logger=logger, default_root_dir=str(run_dir),
                          plugins=[AtomicCheckpointIO()],
                          callbacks=[*callbacks.values(), EpochTimer(), report],
                          enable_progress_bar=entry.on_terminal() if progress is None else progress)
    resume = cfg.train.resume
    if resume:
        _check_resumable(Path(resume), module)
    log.info("training %s on %s: %d train / %d validation trajectories, %d epochs, precision %s; "
             "run folder %s", cfg.model._target_.rsplit(".", 1)[-1], path, len(dm.train_traj),
             len(dm.val_traj), cfg.trainer.max_epochs, precision, run_dir)
    trainer.fit(module, datamodule=dm, ckpt_path=resume)
    out = report.result
    log.info("best checkpoint %s (val/multistep %.4g), gain %s; %.1f s", out["best"],
             out["metrics"]["val_multistep"], out["gain"], out["metrics"]["train_seconds"])
    return {**out, "last": ckpt_dir / "last.ckpt", "tb_dir": Path(logger.log_dir), "dataset": path}


class EpochTimer(Callback):
    """Logs each epoch's time and how long the rest of the run will take at that pace."""

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self.start = time.perf_counter()

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        seconds = time.perf_counter() - self.start
        left = max(0, int(trainer.max_epochs or 0) - trainer.current_epoch - 1)
        log.info("epoch %d/%s: %.1f s, about %.1f min to go", trainer.current_epoch + 1,
                 trainer.max_epochs, seconds, left * seconds / 60)


class FinalReport(Callback):
    """At the end of training, before the logger closes: the design step on the best checkpoint
    (its gain written beside it), and the hyper-parameters with their final metrics into the
    run's one TensorBoard event file (at the last step, no placeholder)."""

    def __init__(self, cfg: DictConfig, checkpoint, ckpt_dir: Path):
        self.cfg, self.checkpoint, self.ckpt_dir = cfg, checkpoint, ckpt_dir
        self.result: dict = {}

    def on_train_start(self, trainer, pl_module) -> None:
        self.start = time.perf_counter()

    def on_train_end(self, trainer, pl_module) -> None:
        seconds = time.perf_counter() - self.start
        checkpoint, ckpt_dir = self.checkpoint, self.ckpt_dir
        if not checkpoint.best_model_path and not (ckpt_dir / "last.ckpt").is_file():
            # fast_dev_run disables checkpointing; keep the run usable downstream all the same
            trainer.save_checkpoint(ckpt_dir / "last.ckpt")
        best = Path(checkpoint.best_model_path or ckpt_dir / "last.ckpt")
        result = design.from_config(models.load_model(best), self.cfg.design)
        gain = models.save_gain(models.gain_path_for(best), result.K, result.report,
                                container(self.cfg.design), best)
        score = checkpoint.best_model_score
        if score is None:  # no monitored checkpoint (fast_dev_run): the last validation value
            score = trainer.callback_metrics.get("val/multistep", float("nan"))
        metrics = {"val_multistep": float(score), "train_seconds": round(seconds, 1),
                   "epochs": trainer.current_epoch,
                   "spectral_radius": result.report["spectral_radius"]}
        hp_metrics = {"hp/val_multistep": metrics["val_multistep"],
                      "hp/spectral_radius": metrics["spectral_radius"]}
        if trainer.logger is not None:
            trainer.logger.log_hyperparams(_flat_hparams(self.cfg), hp_metrics,
                                           step=trainer.global_step)
        self.result = {"metrics": metrics, "best": best, "gain": gain}


def _check_resumable(path: Path, module) -> None:
    """Refuse, before Lightning half-restores it, a checkpoint this run cannot continue."""
    from deepksoc.errors import ModelFileError
    from deepksoc.models.io import safe_torch_load

    if not path.is_file():
        raise ModelFileError(f"train.resume: no such checkpoint {path}")
    hp = safe_torch_load(path, "checkpoint").get("hyper_parameters", {})
    keys = ("state_dim", "input_dim", "latent_dim", "width", "depth", "constant", "horizon")
    differ = {k: (hp.get(k), module.hparams[k]) for k in keys if hp.get(k) != module.hparams[k]}
    if differ:
        detail = ", ".join(f"{k}: checkpoint {a!r} vs this run {b!r}" for k, (a, b) in differ.items())
        raise ModelFileError(f"train.resume: {path} was trained with other settings ({detail}); "
                             f"resume with the run's own config")


def _flat_hparams(cfg) -> dict:
    out = {}

    def walk(prefix, node):
        for k, v in node.items():
            if isinstance(v, dict):
                walk(f"{prefix}.{k}", v)
            elif isinstance(v, (int, float, str, bool)) and not k.startswith("_"):
                out[f"{prefix}.{k}"] = v

    for group in ("model", "datamodule", "train", "design"):
        walk(group, container(cfg[group]))
    return out


schemas.register()


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="train")
@entry.task("deepksoc.train")
def hydra_main(cfg: DictConfig) -> float:
    torch.set_default_dtype(torch.float64)
    out = train(cfg)
    print(f"best checkpoint {out['best']} (val/multistep {out['metrics']['val_multistep']:.4g}); "
          f"gain {out['gain']}; {out['metrics']['train_seconds']} s")
    return out["metrics"]["val_multistep"]  # the value an Optuna sweeper minimises


def main() -> None:
    """The command line (``python -m deepksoc.train``, ``deepksoc-train``)."""
    entry.run(hydra_main)
