"""``python -m deepksoc.train``: train the deep Koopman model, checkpoint it, design K_Ψ on the best.

Each run's folder (Hydra's) holds its config (.hydra/), checkpoints/ (best.ckpt, last.ckpt),
the TensorBoard logs (tb/), and best.gain.pt beside best.ckpt.
"""

from __future__ import annotations

import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from deepksoc import design as design_lib
from deepksoc import info_state, models, systems
from deepksoc.cli import schemas
from deepksoc.cli import simulate as simulate_cli
from deepksoc.config import config_dir, plain, require_complete
from deepksoc.data.windows import WindowDataModule
from deepksoc.errors import ConfigError

DOUBLE_PRECISION = ("64-true", "64")  # Lightning's spellings of float64
HALF_PRECISION = ("16-true", "bf16-true")  # ("16" and "bf16" mean the mixed settings)


def dataset_path(cfg: DictConfig) -> Path:
    """``train.data_path`` if given, else the configured dataset, generated once and reused."""
    if cfg.train.data_path:
        return Path(cfg.train.data_path)
    d = cfg.data
    path = Path("data") / f"{cfg.system.name}_{d.name}_N{d.n_traj}_T{d.horizon}_seed{d.seed}.npz"
    if not path.is_file():
        sim_cfg = OmegaConf.create({"system": cfg.system, "data": d, "out": str(path),
                                    "compile": "auto"})
        simulate_cli.generate(sim_cfg)
    return path


def train(cfg: DictConfig, run_dir: str | Path | None = None) -> dict:
    """Fit, checkpoint, design. Returns metrics and paths (tests call this directly)."""
    import lightning as L
    from lightning.pytorch.callbacks import LearningRateMonitor, ModelCheckpoint
    from lightning.pytorch.loggers import TensorBoardLogger

    from deepksoc.models.lightning_module import AtomicCheckpointIO, KoopmanModule

    require_complete(cfg, "deepksoc.train")
    run_dir = Path(run_dir or HydraConfig.get().runtime.output_dir)
    system = systems.from_config(cfg.system)
    t = cfg.train
    m = cfg.model
    if m.kind != "deep":
        raise ConfigError(f"model.kind: python -m deepksoc.train trains 'deep', got {m.kind!r} "
                          f"(DMD is fitted in closed form by python -m deepksoc.fit)")
    L.seed_everything(int(t.seed), workers=True)
    path = dataset_path(cfg)
    dm = WindowDataModule(path, horizon=int(m.horizon), batch_size=int(t.batch_size),
                          val_fraction=float(t.val_fraction), seed=int(t.seed),
                          segment=t.segment, stride=int(t.stride))
    dm.setup("fit")
    d = info_state.eta_dim(system.state_dim)
    if dm.train_eta.shape[-1] != d:
        raise ConfigError(f"dataset {path} has η of dimension {dm.train_eta.shape[-1]}, system "
                          f"'{system.name}' needs {d}")
    module = KoopmanModule(
        state_dim=system.state_dim, input_dim=system.input_dim, latent_dim=int(m.latent_dim),
        width=int(m.width), depth=int(m.depth), activation=str(m.activation),
        constant=bool(m.constant), eta_mean=dm.eta_mean.tolist(), eta_std=dm.eta_std.tolist(),
        horizon=int(m.horizon), discount=float(m.discount), w_prediction=float(m.w_prediction),
        w_latent=float(m.w_latent), w_stab=float(m.w_stab), stab_margin=float(m.stab_margin),
        riccati_iters=int(m.riccati_iters), lr=float(m.lr), weight_decay=float(m.weight_decay))
    if m.init_from_dmd:
        module.model.init_from_dmd(models.fit_dmd(dm.train_eta, dm.train_u, ridge=1e-9))
    precision = str(cfg.trainer.precision)
    if precision in HALF_PRECISION:
        raise ConfigError(f"trainer.precision={precision} keeps A and B in half precision, which "
                          f"the stabilisability loss (Riccati solves, eigenvalues) cannot use; "
                          f"use 64-true, 32-true or a mixed setting (16-mixed, bf16-mixed)")
    if precision not in DOUBLE_PRECISION:
        # Lightning itself converts the module for 64-true; 32-true and the mixed settings
        # expect float32 parameters. The saved model is read back in float64 for the design
        # either way.
        module.float()
    ckpt_dir = run_dir / "checkpoints"
    checkpoint = ModelCheckpoint(dirpath=ckpt_dir, filename="best", monitor="val/multistep",
                                 mode="min", save_last=True)
    logger = TensorBoardLogger(save_dir=str(run_dir), name=str(cfg.logger.name), version="")
    trainer = L.Trainer(**plain(cfg.trainer), logger=logger, default_root_dir=str(run_dir),
                        plugins=[AtomicCheckpointIO()],
                        callbacks=[checkpoint, LearningRateMonitor(logging_interval="epoch")])
    if t.resume:
        _check_resumable(Path(t.resume), module)
    start = time.perf_counter()
    trainer.fit(module, datamodule=dm, ckpt_path=t.resume)
    seconds = time.perf_counter() - start
    if not checkpoint.best_model_path and not (ckpt_dir / "last.ckpt").is_file():
        # fast_dev_run disables checkpointing; keep the run usable downstream all the same
        trainer.save_checkpoint(ckpt_dir / "last.ckpt")
    best = Path(checkpoint.best_model_path or ckpt_dir / "last.ckpt")
    model = models.load_model(best)
    c = cfg.design
    result = design_lib.design_lifted(model, c.weighting, plain(c.Q), plain(c.R),
                                      float(c.uncertainty_weight), discount=c.discount)
    gain = models.save_gain(models.gain_path_for(best), result.K, result.report,
                            OmegaConf.to_container(c, resolve=True), best)
    score = checkpoint.best_model_score
    if score is None:  # no monitored checkpoint (fast_dev_run): the last validation value
        score = trainer.callback_metrics.get("val/multistep", float("nan"))
    metrics = {"val_multistep": float(score),
               "train_seconds": round(seconds, 1), "epochs": trainer.current_epoch,
               "spectral_radius": result.report["spectral_radius"]}
    logger.log_hyperparams(_flat_hparams(cfg), {"hp/val_multistep": metrics["val_multistep"],
                                                "hp/spectral_radius": metrics["spectral_radius"]})
    logger.finalize("success")
    return {"metrics": metrics, "best": best, "last": ckpt_dir / "last.ckpt", "gain": gain,
            "tb_dir": Path(logger.log_dir), "dataset": path}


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
    for group in ("model", "train", "design"):
        for k, v in OmegaConf.to_container(cfg[group], resolve=True).items():
            if isinstance(v, (int, float, str, bool)):
                out[f"{group}.{k}"] = v
    return out


schemas.register()


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="train")
def main(cfg: DictConfig) -> float:
    torch.set_default_dtype(torch.float64)
    out = train(cfg)
    print(f"best checkpoint {out['best']} (val/multistep {out['metrics']['val_multistep']:.4g}); "
          f"gain {out['gain']}; {out['metrics']['train_seconds']} s")
    return out["metrics"]["val_multistep"]  # the value an Optuna sweeper minimises
