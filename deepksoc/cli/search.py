"""``python -m deepksoc.search``: direct policy search, the best-in-class belief feedback.

Builds the plant (``system/``), the filter (``filter/``), the policy module (``policy/``: affine
or MLP, started at the CE-LQR gain), the trainer, logger and callbacks from their groups, and
trains by backpropagation through the closed loop (:mod:`deepksoc.search`). The run folder
(Hydra's) holds its config (.hydra/), checkpoints/ (best.ckpt: the lowest validation realised
cost; last.ckpt) and the TensorBoard logs (tb/). ``policies.load(best.ckpt)`` and
``python -m deepksoc.evaluate +eval.models.search=<best.ckpt>`` run it on held-out seeds.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from omegaconf import DictConfig

from deepksoc import design, filters, info_state, schemas, search, simulate, systems
from deepksoc.cli import _entry as entry
from deepksoc.cli.train import EpochTimer, build_callbacks
from deepksoc.config import config_dir, container, instantiate, plain, require_complete
from deepksoc.costs import weight_matrix
from deepksoc.errors import ConfigError, ModelFileError

log = logging.getLogger("deepksoc.search")
# the MLP's input statistics come from the start policy on seeds apart from training and validation
STATISTICS_SEED = 900_000
STATISTICS_STEPS = 300


def start_statistics(system, filt, K0, s) -> tuple[list[float], list[float]]:
    """Mean and standard deviation of η under the start policy (CE-LQR) on 64 seeds."""
    seeds = range(STATISTICS_SEED + int(s.seed), STATISTICS_SEED + int(s.seed) + 64)
    noise = simulate.seed_noise(system, seeds, min(STATISTICS_STEPS, int(s.val_horizon)),
                                truncation=s.truncation, x0=s.x0)
    run = simulate.closed_loop(system, lambda m, c: -(m @ K0.T), noise, filter=filt,
                               compile=False)
    eta = run.eta[(run.diverged < 0)].reshape(-1, info_state.eta_dim(system.state_dim))
    return eta.mean(0).tolist(), eta.std(0).tolist()


def module_settings(s) -> dict:
    """The ``search`` node's loop settings as the module's keyword arguments."""
    keys = ("n_seeds", "window", "burn_in", "episode", "steps_per_epoch", "val_seeds",
            "val_horizon", "val_seed", "seed", "x0", "truncation", "Q", "R", "cost_cap")
    return {k: plain(s[k]) if k in ("Q", "R") else _value(s[k]) for k in keys}


def _value(v):
    return getattr(v, "value", v)


class ValidationLog(Callback):
    """Logs each validation's realised cost beside the epoch timer's line."""

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        cost = trainer.callback_metrics.get("val/realised_cost")
        if cost is not None and not trainer.sanity_checking:
            log.info("epoch %d: validation realised cost %.4g", trainer.current_epoch + 1,
                     float(cost))


def search_run(cfg: DictConfig, run_dir: str | Path | None = None) -> dict:
    """Build, train, report. Returns costs and paths (tests call this directly)."""
    import lightning as L

    from deepksoc.models.lightning_module import AtomicCheckpointIO

    require_complete(cfg, "deepksoc.search")
    run_dir = Path(run_dir or HydraConfig.get().runtime.output_dir)
    system = systems.from_config(cfg.system)
    filt = filters.resolve(cfg.filter, system)
    s = cfg.search
    # checked here so that a bad weight is named by its key before anything is built
    weight_matrix("search.Q", plain(s.Q), system.state_dim)
    weight_matrix("search.R", plain(s.R), system.input_dim, definite=True)
    L.seed_everything(int(s.seed), workers=True)
    K0 = design.ce_gain(system, plain(s.Q), plain(s.R)).K
    eta_mean, eta_std = start_statistics(system, filt, K0, s)
    module = instantiate(cfg.policy, "policy", _convert_="all", state_dim=system.state_dim,
                         input_dim=system.input_dim, gain0=K0.tolist(), eta_mean=eta_mean,
                         eta_std=eta_std, system=system.params(), filter=filt.params(),
                         plant=system, **module_settings(s))
    if not isinstance(module, search.PolicySearchModule):
        raise ConfigError(f"policy: python -m deepksoc.search trains a PolicySearchModule, "
                          f"{cfg.policy._target_} built a {type(module).__name__}")
    ckpt_dir = run_dir / "checkpoints"
    callbacks = build_callbacks(cfg, ckpt_dir)
    checkpoint = next((c for c in callbacks.values() if isinstance(c, ModelCheckpoint)), None)
    if checkpoint is None:
        raise ConfigError("callbacks: no ModelCheckpoint configured; the search would keep no "
                          "best.ckpt (callbacks=search has one)")
    logger = instantiate(cfg.logger, "logger",
                         **({"save_dir": str(run_dir)} if cfg.logger.get("save_dir") is None else {}))
    progress = cfg.trainer.enable_progress_bar
    trainer = instantiate(cfg.trainer, "trainer", logger=logger, default_root_dir=str(run_dir),
                          plugins=[AtomicCheckpointIO()], callbacks=[*callbacks.values(), EpochTimer(),
                                                                ValidationLog()],
                          enable_progress_bar=entry.on_terminal() if progress is None else progress)
    resume = s.resume
    start_cost = None
    if resume:
        _check_resumable(Path(resume), module)
    else:
        start_cost = search.validation_cost(system, module.searched_policy(), module.hparams)
        log.info("start policy (CE-LQR gain): validation realised cost %.4g", start_cost)
    log.info("policy search: %s policy, system %s, %s, %d loops x %d-step windows, %d epochs x "
             "%d steps; run folder %s", module.hparams.policy, system.name,
             filters.describe(filt), s.n_seeds, s.window, cfg.trainer.max_epochs,
             s.steps_per_epoch, run_dir)
    start = time.perf_counter()
    trainer.fit(module, ckpt_path=resume)
    seconds = time.perf_counter() - start
    best = Path(checkpoint.best_model_path or ckpt_dir / "last.ckpt")
    if not best.is_file():
        trainer.save_checkpoint(ckpt_dir / "last.ckpt")
        best = ckpt_dir / "last.ckpt"
    score = checkpoint.best_model_score
    best_cost = float(score) if score is not None else float("nan")
    if trainer.logger is not None:
        trainer.logger.log_hyperparams(
            {f"policy.{k}": v for k, v in container(cfg.policy).items() if not k.startswith("_")}
            | {f"search.{k}": _value(v) for k, v in module_settings(s).items()
               if isinstance(_value(v), (int, float, str, bool))},
            {"hp/val_realised_cost": best_cost}, step=trainer.global_step)
    log.info("best checkpoint %s: validation realised cost %.4g (start %s); %.1f s", best,
             best_cost, "n/a" if start_cost is None else f"{start_cost:.4g}", seconds)
    return {"best": best, "last": ckpt_dir / "last.ckpt", "best_cost": best_cost,
            "start_cost": start_cost, "seconds": round(seconds, 1), "tb_dir": Path(logger.log_dir)}


def _check_resumable(path: Path, module) -> None:
    """Refuse, before Lightning half-restores it, a checkpoint this run cannot continue."""
    if not path.is_file():
        raise ModelFileError(f"search.resume: no such checkpoint {path}")
    if not search.is_search_checkpoint(path):
        raise ModelFileError(f"search.resume: {path} is not a policy-search checkpoint")
    from deepksoc.models.io import safe_torch_load

    hp = safe_torch_load(path, "checkpoint").get("hyper_parameters", {})
    differ = {k: (hp.get(k), module.hparams[k]) for k in search.module.RESUME_KEYS
              if hp.get(k) != module.hparams[k]}
    if differ:
        detail = ", ".join(f"{k}: checkpoint {a!r} vs this run {b!r}" for k, (a, b) in differ.items())
        raise ModelFileError(f"search.resume: {path} was made with other settings ({detail}); "
                             f"resume with the run's own config")
    filters.check_recorded(filters.from_record(hp.get("filter")), module._filter(),
                           f"search.resume: {path}")


schemas.register()


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="search")
@entry.task("deepksoc.search")
def hydra_main(cfg: DictConfig) -> float:
    torch.set_default_dtype(torch.float64)
    out = search_run(cfg)
    start = "" if out["start_cost"] is None else f" (start policy {out['start_cost']:.4g})"
    print(f"best checkpoint {out['best']}: validation realised cost {out['best_cost']:.4g}"
          f"{start}; {out['seconds']} s")
    return out["best_cost"]  # the value an Optuna sweeper minimises


def main() -> None:
    """The command line (``python -m deepksoc.search``, ``deepksoc-search``)."""
    entry.run(hydra_main)
