"""The two Lightning runs, over one skeleton (:func:`run_lightning`): training the deep Koopman
model (:func:`train`) and the direct policy search (:func:`search`).

The skeleton builds every component from its config group by ``_target_`` (the callbacks, one
of which must be a ``ModelCheckpoint``; the logger; the trainer, with atomic checkpoint writes),
resumes from a checkpoint it checks first, logs each epoch's time, and at the end, before the
logger closes, hands the best checkpoint to the run's own finish (the deep model's gain, the
search's costs) and logs the hyper-parameters with the final metrics. A run folder (Hydra's)
holds .hydra/, checkpoints/ (best.ckpt, last.ckpt), tb/ and, once finished, step.json: a rerun
into the same folder with the same config returns the finished run, and a run killed there
resumes from its last.ckpt.
"""

from __future__ import annotations

import logging
import math
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import lightning as L
import torch
from hydra.core.hydra_config import HydraConfig
from lightning.pytorch.callbacks import Callback, ModelCheckpoint, ProgressBar, TQDMProgressBar
from lightning.pytorch.plugins.io import TorchCheckpointIO
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from deepksoc import (
    _lock,
    config,
    costs,
    design,
    filters,
    info_state,
    library_noise,
    models,
    policies,
    systems,
    threads,
)
from deepksoc._atomic import atomic_write
from deepksoc._faults import checkpoint as kill_point
from deepksoc.config import container, instantiate, require_complete
from deepksoc.data.windows import WindowDataModule
from deepksoc.errors import ConfigError, DesignError, ModelFileError, UnstabilisableError
from deepksoc.models.io import safe_torch_load
from deepksoc.models.lightning_module import KoopmanModule
from deepksoc.pipeline import cache, runs, steps
from deepksoc.pipeline.validation import ClosedLoopValidation
from deepksoc.policies.searched import base_policy, feature_map, is_search_checkpoint, load_policy
from deepksoc.search.loop import clearly_better, start_statistics
from deepksoc.search.module import RESUME_KEYS, PolicySearchModule

DOUBLE_PRECISION = ("64-true", "64")  # Lightning's spellings of float64
HALF_PRECISION = ("16-true", "bf16-true")  # ("16" and "bf16" mean the mixed settings)
# OmegaConf checks Enums by name, and Lightning's spellings ("32-true") are no names: the
# precision is checked here, before anything is built
PRECISIONS = ("64-true", "64", "32-true", "32", "16-mixed", "bf16-mixed", "16", "bf16",
              *HALF_PRECISION)
# what a training run may return to a sweeper (train.objective): metrics of its best checkpoint
OBJECTIVES = ("val_multistep", "val_realised_cost")
OUTPUTS = ("checkpoints", "tb")
RUN_KEY = "deepksoc_run"  # the checkpoint entry of the run's own settings


class AtomicCheckpointIO(TorchCheckpointIO):
    """Checkpoints written through :func:`deepksoc._atomic.atomic_write` (temporary file,
    fsync, rename): a run killed while saving leaves the previous ``last.ckpt`` intact,
    never a truncated one that a resume would choke on."""

    def save_checkpoint(self, checkpoint, path, storage_options=None) -> None:
        if storage_options is not None:
            raise TypeError("AtomicCheckpointIO takes no storage_options")
        atomic_write(path, lambda fh: torch.save(checkpoint, fh))


class EpochTimer(Callback):
    """Logs each epoch's losses and time, and how long the rest of the run will take at the
    mean pace of the epochs so far (one slow epoch does not make the estimate jump); the kill
    point ``<step>.epoch<N>`` as epoch N (1-based) starts, the epochs before it checkpointed."""

    def __init__(self, log: logging.Logger, step: str):
        # not `self.log`: Lightning binds its module's log() to that name on every callback
        self.messages, self.step = log, step
        self.seconds: list[float] = []

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        kill_point(f"{self.step}.epoch{trainer.current_epoch + 1}")
        self.start = time.perf_counter()

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        self.seconds.append(time.perf_counter() - self.start)
        left = max(0, int(trainer.max_epochs or 0) - trainer.current_epoch - 1)
        to_go = left * sum(self.seconds) / len(self.seconds)
        self.messages.info("epoch %d/%s: %s%.1f s, about %s to go", trainer.current_epoch + 1,
                           trainer.max_epochs, _losses(trainer), self.seconds[-1],
                           f"{to_go:.0f} s" if to_go < 120 else f"{to_go / 60:.1f} min")


def _losses(trainer) -> str:
    """The epoch's training loss and the metrics its module shows on the progress bar."""
    metrics = trainer.callback_metrics
    keys = [k for k in ("train/total", "val/total", *trainer.progress_bar_metrics)
            if k in metrics and not k.endswith("_step")]
    return "".join(f"{k.removesuffix('_epoch')} {float(metrics[k]):.4g}, "
                   for k in dict.fromkeys(keys))


class OneBasedProgressBar(TQDMProgressBar):
    """Lightning's bar with epochs counted as the log counts them: "Epoch 1/3", not "Epoch 0"."""

    def on_train_epoch_start(self, trainer, *args) -> None:
        super().on_train_epoch_start(trainer, *args)
        self.train_progress_bar.set_description(
            f"Epoch {trainer.current_epoch + 1}/{trainer.max_epochs}")


class _LastEveryEpoch(Callback):
    """``last.ckpt`` at the end of every epoch. Lightning (2.6) writes ``save_last``'s file only
    when its monitored checkpoint is saved too, so after an epoch that did not improve, a killed
    run would resume from the last improving epoch and do the epochs since again. It writes
    before the checkpoint callback (Lightning runs those last), which overwrites it with its own
    where the epoch improved: the file is this epoch's either way."""

    def __init__(self, checkpoint: ModelCheckpoint):
        self.checkpoint = checkpoint

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        if self.checkpoint.save_last and self.checkpoint.dirpath and not trainer.fast_dev_run:
            name = self.checkpoint.CHECKPOINT_NAME_LAST + self.checkpoint.FILE_EXTENSION
            trainer.save_checkpoint(Path(self.checkpoint.dirpath) / name)


class _Finish(Callback):
    """At the end of training, before the logger closes: the run's ``finish(trainer, best)``
    (best: the best checkpoint, one saved now where none was monitored), then the
    hyper-parameters with the metrics it returns into the run's one TensorBoard event file."""

    def __init__(self, checkpoint: ModelCheckpoint, ckpt_dir: Path, finish: Callable,
                 hparams: dict):
        self.checkpoint, self.ckpt_dir, self.finish, self.hparams = (checkpoint, ckpt_dir,
                                                                      finish, hparams)
        self.result: dict = {}
        # each validated epoch's val/* metrics: those of the best checkpoint whatever it monitors
        self.history: dict[int, dict[str, float]] = {}

    def on_validation_end(self, trainer, pl_module) -> None:
        if not trainer.sanity_checking:
            self.history[trainer.current_epoch] = {
                k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}

    def state_dict(self) -> dict:  # kept in the checkpoints: a resumed run knows its past
        return {"history": {str(k): v for k, v in self.history.items()}}

    def load_state_dict(self, state_dict: dict) -> None:
        self.history = {int(k): v for k, v in state_dict.get("history", {}).items()}

    def on_train_start(self, trainer, pl_module) -> None:
        self.start = time.perf_counter()

    def on_save_checkpoint(self, trainer, pl_module, checkpoint) -> None:
        # what a resume must share with the run it continues (its schedule is set for it)
        checkpoint[RUN_KEY] = {"max_epochs": trainer.max_epochs}

    def on_train_end(self, trainer, pl_module) -> None:
        seconds = time.perf_counter() - self.start
        if not self.checkpoint.best_model_path and not (self.ckpt_dir / "last.ckpt").is_file():
            # fast_dev_run disables checkpointing; keep the run usable downstream all the same
            trainer.save_checkpoint(self.ckpt_dir / "last.ckpt")
        best = Path(self.checkpoint.best_model_path or self.ckpt_dir / "last.ckpt")
        score = self.checkpoint.best_model_score
        epoch = safe_torch_load(best, "checkpoint").get("epoch") if best.is_file() else None
        result = self.finish(trainer, best, None if score is None else float(score),
                             at_best=self.history.get(epoch, {}), epoch=epoch)
        result["metrics"]["train_seconds"] = round(seconds, 1)
        if epoch is not None:  # the chosen checkpoint's epoch, counted from 1 as the log counts
            result["metrics"].setdefault("best_epoch", int(epoch) + 1)
        if trainer.logger is not None:
            trainer.logger.log_hyperparams(self.hparams, result.pop("hp_metrics"),
                                           step=trainer.global_step)
        self.result = {**result, "best": best}


def run_lightning(cfg: DictConfig, module, *, run_dir: Path, step: str, log: logging.Logger,
                  resume: Path | None, check_resume: Callable, finish: Callable, hparams: dict,
                  datamodule=None, extra_callbacks=(), context: dict | None = None,
                  discard_stale: bool = False) -> dict:
    """Fit ``module`` with the trainer, logger and callbacks of ``cfg``; returns ``finish``'s
    result (its ``metrics`` with the training time) with ``best``, ``last`` and ``tb_dir``.

    Args:
        step: 'train' or 'search', for the kill points and messages.
        resume: a checkpoint to continue from (``check_resume(path)`` first refuses one this
            run cannot continue), or None.
        finish: ``finish(trainer, best_checkpoint, best_score, at_best=, epoch=) ->
            {"metrics": {...}, "hp_metrics": {...}, ...}``, run before the logger closes
            (``at_best``: the val/* metrics logged at the best checkpoint's ``epoch``).
        context: what a callback with a ``bind`` method is given (the closed-loop validation's
            system, filter, cost and design: :mod:`deepksoc.pipeline.validation`).
        discard_stale: a ``resume`` this run cannot continue (a killed run of other settings
            left in the folder) is replaced by a fresh run instead of refused (``replace``).
    """
    if resume is not None and discard_stale:
        try:
            check_resume(resume)
        except (ConfigError, ModelFileError) as exc:
            log.info("%s: %s holds a killed run this one cannot continue (%s); it is replaced",
                     step, run_dir, exc)
            resume = None
    ckpt_dir = run_dir / "checkpoints"
    if resume is None:
        _clear_leftovers(run_dir, log)
    callbacks = {}
    for name, node in (cfg.callbacks or {}).items():
        extra = {}
        if node.get("_target_", "").endswith("ModelCheckpoint"):
            if node.get("dirpath") is None:
                extra["dirpath"] = str(ckpt_dir)
            # best.ckpt and last.ckpt are the names every later step reads: a file already
            # there (last.ckpt, written by _LastEveryEpoch) is overwritten, never beside it as
            # last-v1.ckpt
            if "enable_version_counter" not in node:
                extra["enable_version_counter"] = False
        callbacks[name] = instantiate(node, f"callbacks.{name}", **extra)
        if context is not None and hasattr(callbacks[name], "bind"):
            callbacks[name].bind(**context)
    checkpoint = next((c for c in callbacks.values() if isinstance(c, ModelCheckpoint)), None)
    if checkpoint is None:
        raise ConfigError(f"callbacks: no ModelCheckpoint configured; the {step} would keep no "
                          f"best.ckpt (callbacks=default and callbacks=search have one)")
    logger = instantiate(cfg.logger, "logger",
                         **({"save_dir": str(run_dir)} if cfg.logger.get("save_dir") is None else {}))
    done = _Finish(checkpoint, ckpt_dir, finish, hparams)
    progress = cfg.trainer.enable_progress_bar
    show_bar = steps.on_terminal() if progress is None else bool(progress)
    # a bar the config adds (+callbacks.bar=...) is used as it is
    bar = ([OneBasedProgressBar()] if show_bar and not any(
        isinstance(c, ProgressBar) for c in callbacks.values()) else [])
    trainer = instantiate(cfg.trainer, "trainer", logger=logger, default_root_dir=str(run_dir),
                          plugins=[AtomicCheckpointIO()],
                          callbacks=[*callbacks.values(), EpochTimer(log, step),
                                     _LastEveryEpoch(checkpoint), *extra_callbacks, done,
                                     *bar],
                          enable_progress_bar=show_bar)
    if resume is not None:
        check_resume(resume)
        log.info("%s: resuming from %s", step, resume)
    try:
        trainer.fit(module, datamodule=datamodule, ckpt_path=resume)
    except SystemExit:
        if trainer.interrupted:  # Lightning ends a Ctrl-C with exit(1): the caller says more
            raise KeyboardInterrupt from None
        raise
    return {**done.result, "last": ckpt_dir / "last.ckpt", "tb_dir": Path(logger.log_dir),
            "monitor": checkpoint.monitor}


def _search_base(option, system, filt, cost) -> tuple[dict, object] | None:
    """``search.base``: its ``conf/policy`` node (resolved: a hyper-parameter of the checkpoint)
    and the policy built of it for the plant; None without one. ``option``: a ``conf/policy``
    option's name, or a node composed where its settings resolve (the benchmark's problem:
    ``Problem.policy_node``)."""
    if option is None:
        return None
    if OmegaConf.is_config(option):
        node = container(option)
        return node, base_policy(node, system=system, filter=filt, cost=cost)
    if config.config_file(f"policy/{option}.yaml") is None:
        raise ConfigError(f"search.base: no policy option {option!r} (conf/policy/: "
                          f"{', '.join(config.group_options('policy'))})")
    try:
        node = container(config.load_option("policy", option))
    except OmegaConfBaseException as exc:
        raise ConfigError(f"search.base: the policy option {option!r} reads settings of another "
                          f"step ({str(exc).splitlines()[0]}); a search's base is a policy "
                          f"of the belief alone (e.g. ce_lqr, ce_gain, cautious)") from exc
    return node, base_policy(node, system=system, filter=filt, cost=cost)


def _save_weights(trainer, module, state: dict, path: Path) -> None:
    """``module`` with the weights ``state`` written as the checkpoint ``path`` (whole or not
    at all); the module keeps its own weights."""
    own = {k: v.clone() for k, v in module.state_dict().items()}
    module.load_state_dict(state)
    part = path.with_name(path.name + ".part")
    try:
        trainer.save_checkpoint(part)
        part.replace(path)
    finally:
        module.load_state_dict(own)
        part.unlink(missing_ok=True)


def _parameter_count(module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def _clear_leftovers(run_dir: Path, log: logging.Logger) -> None:
    """A run that starts afresh in a folder where a killed one left checkpoints or event files
    (killed before its first last.ckpt) removes them: a folder holds one run, and Lightning
    would otherwise name the new checkpoints best-v1.ckpt beside the stale ones."""
    stale = [run_dir / name for name in OUTPUTS if (run_dir / name).exists()]
    if stale:
        log.info("removing what an interrupted run left in %s: %s", run_dir,
                 ", ".join(p.name for p in stale))
    for path in stale:
        shutil.rmtree(path)


def _resume_plan(explicit, run_dir: Path, key: str, max_epochs,
                 log: logging.Logger, replace: bool = False) -> tuple[Path | None, Path]:
    """(checkpoint to continue from, run folder): the configured checkpoint, continued in the
    run folder that holds it (``<run>/checkpoints/``: its best checkpoint, score and event
    files carry on), else this folder's own last.ckpt, left there by a run that was killed.

    A folder marked finished is not resumed from. A resume continues the run it comes from,
    whose learning-rate schedule was set for its ``trainer.max_epochs``: a resume with another
    value is refused (restored, the schedule would run out and train the new epochs at
    learning rate 0) — unless the folder's own killed run is to be ``replace``d (the library's
    steps: a changed setting is a new run)."""
    if explicit:
        resume = Path(explicit)
        if not resume.is_file():
            raise ModelFileError(f"{key}: no such checkpoint {resume}")
        if resume.parent.name == "checkpoints" and resume.parent.parent.resolve() != run_dir.resolve():
            run_dir = resume.parent.parent
            log.info("%s: continuing the run in its own folder %s", key, run_dir)
    else:
        # a killed run's last.ckpt; a finished run's is no resume (the folder's own check decides)
        last = run_dir / "checkpoints" / "last.ckpt"
        resume = last if last.is_file() and not (run_dir / cache.MARKER).is_file() else None
    if resume is not None:
        recorded = safe_torch_load(resume, "checkpoint").get(RUN_KEY, {}).get("max_epochs")
        if recorded is not None and recorded != max_epochs and replace and not explicit:
            log.info("%s: %s holds a killed run of trainer.max_epochs=%s; it is replaced",
                     key, run_dir, recorded)
            return None, run_dir
        if recorded is not None and recorded != max_epochs:
            raise ConfigError(
                f"{key}: {resume} continues a run of trainer.max_epochs={recorded}, and this one "
                f"asks for {max_epochs}; its learning-rate schedule and best checkpoint belong "
                f"to {recorded} epochs. Resume with trainer.max_epochs={recorded}, or train for "
                f"{max_epochs} epochs as a new run in another folder (hydra.run.dir=...)")
    return resume, run_dir


def _check_hparams(path: Path, hparams: dict, keys, what: str) -> dict:
    """Refuse, before Lightning half-restores it, a checkpoint of other settings."""
    if not path.is_file():
        raise ModelFileError(f"{what}: no such checkpoint {path}")
    hp = safe_torch_load(path, "checkpoint").get("hyper_parameters", {})
    differ = {k: (hp.get(k), hparams[k]) for k in keys if hp.get(k) != hparams[k]}
    if differ:
        detail = ", ".join(f"{k}: checkpoint {a!r} vs this run {b!r}" for k, (a, b) in differ.items())
        raise ModelFileError(f"{what}: {path} was made with other settings ({detail}); resume "
                             f"with the run's own config, or start in another run folder")
    return hp


def _finished(run_dir: Path, step: str, key: str, replace: bool,
              resume: Path | None = None, resume_key: str = "", older=()) -> dict | None:
    try:
        record = cache.finished(run_dir, step, key, replace=replace, outputs=OUTPUTS, older=older)
    except ConfigError as exc:
        if resume is None or (run_dir / "checkpoints") != resume.parent:
            raise
        raise ConfigError(f"{resume_key}: {resume} belongs to the finished {step} run in "
                          f"{run_dir}, made with another configuration; a finished run is not "
                          f"continued: train as a new run in another folder "
                          f"(hydra.run.dir=...)") from exc
    return None if record is None else runs.result(record)


def run_hparams(cfg: DictConfig, groups, step: str, system) -> dict:
    """The scalar settings of ``groups`` of ``cfg`` (dotted keys), the system's name and
    constructor arguments (configured or read from the dataset), and, run by its own command
    line (``python -m deepksoc.<step>``), each group's chosen option (``choice.system: paper``):
    what TensorBoard's hparams view lists."""
    out = _flat({g: container(cfg[g]) for g in groups if cfg.get(g) is not None})
    out.update(_flat({"system": {**system.params()["arguments"], "name": system.name}}))
    if HydraConfig.initialized() and HydraConfig.get().job.config_name == step:
        out.update({f"choice.{k}": str(v) for k, v in HydraConfig.get().runtime.choices.items()
                    if not k.startswith("hydra") and v is not None})
        out.setdefault("choice.system", system.name)  # system=null: the dataset's
    return out


def _flat(groups: dict) -> dict:
    out = {}

    def walk(prefix, node):
        for k, v in node.items():
            if isinstance(v, dict):
                walk(f"{prefix}.{k}", v)
            elif isinstance(v, (int, float, str, bool)) and not k.startswith("_"):
                out[f"{prefix}.{k}"] = v

    for group, node in groups.items():
        walk(group, node)
    return out


# -- train: the deep Koopman model -----------------------------------------------------------

TRAIN_LOG = logging.getLogger("deepksoc.train")


def objective(cfg: DictConfig) -> str:
    """``train.objective``, checked: a metric the run records (the closed-loop one only where
    the ``closed_loop`` callback runs)."""
    name = cfg.train.objective
    if name not in OBJECTIVES:
        raise ConfigError(f"train.objective={name}: one of {', '.join(OBJECTIVES)}")
    if name == "val_realised_cost" and not any(
            str(node.get("_target_", "")).endswith("ClosedLoopValidation")
            and node.get("every_n_epochs", 0) for node in (cfg.callbacks or {}).values()):
        raise ConfigError("train.objective=val_realised_cost: no closed_loop callback runs "
                          "(callbacks.closed_loop, every_n_epochs >= 1)")
    return name


def dataset_path(cfg: DictConfig) -> Path:
    """``train.data_path`` if given, else the configured dataset, generated once and reused."""
    if cfg.train.data_path:
        return Path(cfg.train.data_path)
    node = cfg.system if cfg.system is not None else systems.default_node()
    sim_cfg = OmegaConf.create({"system": node, "filter": cfg.filter, "data": cfg.data,
                                "out": None, "compile": None})
    return steps.simulate(sim_cfg)[0]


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


def build_module(cfg: DictConfig, system, filt, dm: WindowDataModule) -> KoopmanModule:
    """The KoopmanModule of ``cfg.model`` for this plant and these data's η statistics."""
    # _convert_: plain lists in the hyper-parameters, which the checkpoint stores (weights_only)
    module = instantiate(cfg.model, "model", _convert_="all", state_dim=system.state_dim,
                         input_dim=system.input_dim, eta_mean=dm.eta_mean.tolist(),
                         eta_std=dm.eta_std.tolist(), system=system.params(),
                         filter=filt.params(), dataset=dm.path)
    if not isinstance(module, KoopmanModule):
        raise ConfigError(f"model: python -m deepksoc.train trains a KoopmanModule, "
                          f"{cfg.model._target_} built a {type(module).__name__}")
    if cfg.train.init_from_dmd:
        # the plain Ψ = [η; 1] fit whatever model/dmd.yaml says (init_from_dmd copies that
        # block); a tiny ridge keeps it well posed on any set of windows
        dmd = models.fit_dmd(dm.train_eta, dm.train_u, observables=[], constant=True,
                             ridge=models.WELL_POSED_RIDGE, scale=True)
        module.model.init_from_dmd(dmd)
    return module


# the hyper-parameters a resumed training run must share with its checkpoint
TRAIN_RESUME_KEYS = ("state_dim", "input_dim", "latent_dim", "width", "depth", "constant",
                     "horizon")


@threads.of_config
def train(cfg: DictConfig, run_dir: str | Path, *, replace: bool = False) -> dict:
    """Fit the deep Koopman model, checkpoint it, design K_Ψ on the best checkpoint (its gain
    written beside it). Returns metrics and paths (best, gain, last, tb_dir, dataset).

    A run folder marked finished by the same config (and dataset) returns that run; one of
    another config is refused, or cleared with ``replace``; one with a last.ckpt of a killed
    run resumes from it."""
    require_complete(cfg, "deepksoc.train")
    library_noise.quiet()
    precision = check_precision(cfg)
    objective(cfg)
    resume, run_dir = _resume_plan(cfg.train.resume, Path(run_dir), "train.resume",
                                   cfg.trainer.max_epochs, TRAIN_LOG, replace=replace)
    with _lock.held(run_dir, "train"):
        L.seed_everything(int(cfg.train.seed), workers=True)
        path = dataset_path(cfg)
        dm = instantiate(cfg.datamodule, "datamodule", path=str(path))
        dm.setup("fit")
        system = systems.of_config_or_file(cfg.system, dm.meta.get("system"), f"dataset {path}",
                                           allow=bool(cfg.allow_system_mismatch))
        d = info_state.eta_dim(system.state_dim)
        if dm.train_eta.shape[-1] != d:
            raise ConfigError(f"dataset {path} has η of dimension {dm.train_eta.shape[-1]}, system "
                              f"'{system.name}' needs {d}")
        # the model learns the CE dynamics of its data's filter; a filter= that differs is a mistake
        filt = filters.build(cfg.filter, system).certainty_equivalent()
        filters.check_recorded(filters.from_record(dm.meta.get("filter")), filt, f"dataset {path}")
        cost = costs.build(cfg.cost)
        node = container(cfg.design)
        options = design.readouts.record(node)
        # the dataset by its content, not its path: a moved or copied folder trains nothing again
        key = runs.train_key(cfg, dm.meta.get("sha256") or cache.digest(path))
        # a marker written before the dataset was keyed by content alone (2026-12-24) keyed its
        # path too: a run of the same path is the same run
        path_key = cache.key("train", cfg, ignore=runs.IGNORES, inputs={"dataset": dm.meta.get("sha256")})
        finished = _finished(run_dir, "train", key, replace or bool(cfg.overwrite), resume,
                             "train.resume", older=[path_key])
        if finished is not None:
            TRAIN_LOG.info("train: %s holds this run, finished; reusing it", run_dir)
            return finished
        module = build_module(cfg, system, filt, dm)
        if precision not in DOUBLE_PRECISION:
            # Lightning itself converts the module for 64-true; 32-true and the mixed settings
            # expect float32 parameters. The saved model is read back in float64 for the design
            # either way.
            module.float()

        def finish(trainer, best: Path, score: float | None, at_best: dict,
                   epoch: int | None) -> dict:
            model = models.load_model(best)
            gain, failed, report = None, None, {}
            try:
                result = policies.readouts.design(model, cost, options)
            except DesignError as exc:
                # the training is done and kept (a benchmark reports the controller as failed;
                # a sweep scores it as diverged); only the gain file is missing
                failed = f"{type(exc).__name__}: {exc}"
                TRAIN_LOG.warning("train: the %s design of the best checkpoint %s failed (%s); "
                                  "no gain file written", options.get("readout"), best, failed)
            else:
                report = result.report
                report["ce_check"] = steps.checked_design(model, system, cost, options, result,
                                                          node, str(best), dataset=str(path))
                gain = models.save_gain(models.gain_path_for(best), result.K, result.P, report,
                                        cost.record(), options, best, schedule=result.schedule)
            if score is None:  # no monitored checkpoint (fast_dev_run): the last validation value
                score = float(trainer.callback_metrics.get("val/multistep", float("nan")))
            elif trainer.checkpoint_callback.monitor != "val/multistep":  # the best one's own
                score = at_best.get("val/multistep", float("nan"))
            metrics = {"val_multistep": score, "epochs": trainer.current_epoch,
                       "spectral_radius": report.get("spectral_radius", float("nan")),
                       "design_gap": report["ce_check"]["gap"] if report else math.inf}
            if failed is not None:
                metrics["design_failed"] = failed
            closed_loop = next((c for c in trainer.callbacks
                                if isinstance(c, ClosedLoopValidation)), None)
            if closed_loop is not None:  # the best checkpoint's controller, on the same seeds
                judged = closed_loop.of_epoch(epoch, model)
                metrics.update(val_realised_cost=judged["realised_cost"],
                               val_diverged=judged["diverged"])
            return {"metrics": metrics, "gain": gain,
                    "hp_metrics": {"hp/val_multistep": score,
                                   "hp/spectral_radius": metrics["spectral_radius"]}}

        def check_resume(resume: Path) -> None:
            _check_hparams(resume, module.hparams, TRAIN_RESUME_KEYS, "train.resume")

        TRAIN_LOG.info("training %s (%d parameters) on %s: %d train / %d validation trajectories, "
                       "%d epochs, precision %s, %d thread(s); run folder %s",
                       cfg.model._target_.rsplit(".", 1)[-1], _parameter_count(module), path,
                       len(dm.train_traj), len(dm.val_traj), cfg.trainer.max_epochs, precision,
                       torch.get_num_threads(), run_dir)
        hparams = run_hparams(cfg, ("filter", "data", "model", "datamodule", "trainer", "train",
                                    "cost", "design"), "train", system)
        out = run_lightning(cfg, module, run_dir=run_dir, step="train", log=TRAIN_LOG,
                            resume=resume, check_resume=check_resume,
                            finish=finish, hparams=hparams, datamodule=dm,
                            context={"system": system, "filter": filters.build(cfg.filter, system),
                                     "cost": cost, "options": options, "node": node,
                                     "dataset": str(path)},
                            discard_stale=replace and not cfg.train.resume)
        out["dataset"] = path
        TRAIN_LOG.info("trained %s epoch(s) in %.1f s; best checkpoint %s (val/multistep %.4g), "
                       "gain %s", out["metrics"]["epochs"], out["metrics"]["train_seconds"],
                       out["best"], out["metrics"]["val_multistep"], out["gain"])
        cache.mark(run_dir, "train", key, out)
        return out


# -- search: the direct policy search --------------------------------------------------------

SEARCH_LOG = logging.getLogger("deepksoc.search")
SEARCH_SETTINGS = ("n_seeds", "window", "burn_in", "episode", "steps_per_epoch", "val_seeds",
                   "val_horizon", "val_seed", "seed", "x0", "truncation", "cost_cap")


@threads.of_config
def search(cfg: DictConfig, run_dir: str | Path, *, replace: bool = False) -> dict:
    """Build the plant, filter, cost and policy module, and train by backpropagation through
    the closed loop. Returns costs and paths (best, last, tb_dir); cached and resumed like
    :func:`train`."""
    require_complete(cfg, "deepksoc.search")
    library_noise.quiet()
    s = cfg.search
    if s.resume and Path(s.resume).is_file() and not is_search_checkpoint(Path(s.resume)):
        raise ModelFileError(f"search.resume: {s.resume} is not a policy-search checkpoint")
    resume, run_dir = _resume_plan(s.resume, Path(run_dir), "search.resume",
                                   cfg.trainer.max_epochs, SEARCH_LOG, replace=replace)
    with _lock.held(run_dir, "search"):
        system = systems.build(cfg.system)
        filt = filters.build(cfg.filter, system).certainty_equivalent()
        cost = costs.build(cfg.cost)
        cost.state_weight(system.state_dim), cost.input_weight(system.input_dim)  # shapes, by key
        key = runs.search_key(cfg)
        finished = _finished(run_dir, "search", key, replace or bool(cfg.overwrite), resume,
                             "search.resume")
        if finished is not None:
            SEARCH_LOG.info("search: %s holds this run, finished; reusing it", run_dir)
            return finished
        L.seed_everything(int(s.seed), workers=True)
        base = _search_base(s.base, system, filt, cost)
        K0 = torch.zeros(system.input_dim, system.state_dim, dtype=torch.float64)
        if base is None:
            try:
                K0 = design.ce_gain(system, cost).K
            except UnstabilisableError as exc:
                # a prior with no input authority (Åström–Helmersson with b0 = 0): u = 0 is the start
                SEARCH_LOG.warning("search: no CE-LQR gain at the prior mean (%s); the search "
                                   "starts from u = 0", exc)
        features = cfg.search_policy.get("features")
        features = None if features is None else container(features)
        start = base[1] if base is not None else (lambda m, c: -(m @ K0.T))
        phi = feature_map(features)
        phi.dim(system.state_dim)  # its coordinates the plant's, by key
        eta_mean, eta_std = start_statistics(
            system, filt, start, phi, seed=int(s.seed),
            horizon=int(s.val_horizon), x0=s.x0, truncation=s.truncation)
        settings = {k: v for k, v in container(s).items() if k in SEARCH_SETTINGS}
        # not recursive: the feature map's and the base's nodes are hyper-parameters (plain
        # data in the checkpoint), built by the module
        module = instantiate(cfg.search_policy, "search_policy", _convert_="all",
                             _recursive_=False, state_dim=system.state_dim,
                             input_dim=system.input_dim, gain0=K0.tolist(), eta_mean=eta_mean,
                             eta_std=eta_std, system=system.params(), filter=filt.params(),
                             plant=system, cost=cost.record(), features=features,
                             base=None if base is None else base[0], **settings)
        if not isinstance(module, PolicySearchModule):
            raise ConfigError(f"search_policy: python -m deepksoc.search trains a "
                              f"PolicySearchModule, {cfg.search_policy._target_} built a "
                              f"{type(module).__name__}")
        # the start is a candidate: a search that finds nothing better on the validation seeds
        # returns it (never worse there than the policy it started from)
        start_state = {k: v.clone() for k, v in module.state_dict().items()}
        start_costs = module.validation_costs()
        start_cost = float(start_costs.mean())
        SEARCH_LOG.info("start policy: validation realised cost %.4g", start_cost)

        def check_resume(path: Path) -> None:
            hp = _check_hparams(path, module.hparams, RESUME_KEYS, "search.resume")
            filters.check_recorded(filters.from_record(hp.get("filter")), filt,
                                   f"search.resume: {path}")

        def finish(trainer, best: Path, score: float | None, at_best: dict,
                   epoch: int | None) -> dict:
            metrics = {}
            # the best checkpoint's per-seed costs: its epoch's validation where this run made
            # it (the same weights), else a validation of the checkpoint now (a resumed run)
            kept = module.validated.get(epoch)
            if score is None or not clearly_better(
                    kept if kept is not None else module.validation_costs(load_policy(best)),
                    start_costs):
                SEARCH_LOG.info("search: no searched policy beats the start (validation realised "
                                "cost %.4g; the best %s) by two paired standard errors on the "
                                "validation seeds: best.ckpt is the start", start_cost,
                                "none validated" if score is None else f"{score:.4g}")
                _save_weights(trainer, module, start_state, best)
                score, metrics = start_cost, {"best_epoch": 0}
            return {"metrics": {"best_cost": score, "start_cost": start_cost, **metrics},
                    "best_cost": score, "start_cost": start_cost,
                    "hp_metrics": {"hp/val_realised_cost": score}}

        SEARCH_LOG.info("policy search: %s policy, system %s, %s, %d loops x %d-step windows, %d "
                        "epochs x %d steps; run folder %s", module.hparams.policy, system.name,
                        filt.describe(), s.n_seeds, s.window, cfg.trainer.max_epochs,
                        s.steps_per_epoch, run_dir)
        hparams = run_hparams(cfg, ("filter", "search_policy", "trainer", "cost"), "search", system)
        hparams.update(_flat({"search": settings}))
        out = run_lightning(cfg, module, run_dir=run_dir, step="search", log=SEARCH_LOG,
                            resume=resume, check_resume=check_resume, finish=finish,
                            hparams=hparams, discard_stale=replace and not s.resume)
        out["seconds"] = out["metrics"]["train_seconds"]
        SEARCH_LOG.info("best checkpoint %s: validation realised cost %.4g (start %.4g); %.1f s",
                        out["best"], out["best_cost"], start_cost, out["seconds"])
        cache.mark(run_dir, "search", key, out)
        return out
