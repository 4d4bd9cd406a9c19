"""Every config in conf/ composes, and the training entry runs with it at tiny sizes."""

import csv
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from artefacts import TINY_TRAIN
from google.protobuf import json_format
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2

from deepksoc import schemas
from deepksoc.config import config_dir
from deepksoc.pipeline import training


def _compose(name, *overrides, hydra=False):
    schemas.register()
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides), return_hydra_config=hydra)


# (entry point, group override, a key it sets, the value that shows the override took effect)
GROUP_OVERRIDES = [
    ("simulate", "data=paper", "data.n_traj", 1),
    ("simulate", "data=many", "data.n_traj", 2000),
    ("simulate", "system=linear", "system._target_", "deepksoc.systems.LinearSystem"),
    ("fit", "model=dmd", "model._target_", "deepksoc.models.DMDFit"),
    ("design", "cost=paper", "cost.weighting", "paper"),
    ("design", "cost=reference", "cost.weighting", "reference"),
    ("design", "design=default", "design.discount", None),
    ("evaluate", "eval=default", "eval.x0", "zero"),
    ("evaluate", "eval=light_dark", "eval.horizon", 50),
    ("evaluate", "system=linear", "system.name", "linear"),
    ("evaluate", "filter=ukf", "filter.alpha", 1.0),
    ("evaluate", "cost=reference", "cost.weighting", "reference"),
    ("evaluate", "policy@policy.mpc=mpc", "policy.mpc.horizon", 20),
    ("search", "search_policy=mlp", "search_policy.policy", "mlp"),
    ("search", "cost=paper", "cost.uncertainty_weight", 1.0),
    ("train", "trainer=cpu", "trainer.accelerator", "cpu"),
    ("train", "trainer=gpu", "trainer.accelerator", "gpu"),
    ("train", "trainer=debug", "trainer.fast_dev_run", 2),
    ("train", "experiment=paper_deep", "model.depth", 4),
    ("train", "experiment=paper_deep", "trainer.precision", "32-true"),
    ("train", "experiment=paper_deep", "datamodule.stride", 2),
    ("train", "logger=tensorboard", "logger._target_", "lightning.pytorch.loggers.TensorBoardLogger"),
    ("train", "callbacks=default", "callbacks.model_checkpoint.monitor", "val/multistep"),
    ("train", "datamodule=windows", "datamodule.horizon", 30),
    ("train", "cost=reference", "cost.weighting", "reference"),
    ("demo", "demo.deep_epochs=0", "demo.deep_epochs", 0),
]


@pytest.mark.parametrize("name,override,key,value", GROUP_OVERRIDES,
                         ids=[f"{n}:{o}:{k}" for n, o, k, _ in GROUP_OVERRIDES])
def test_every_config_composes_and_its_override_takes_effect(name, override, key, value):
    extra = {"fit": ["data_path=x"], "design": ["model_path=x"]}.get(name, [])
    cfg = _compose(name, override, *extra)
    OmegaConf.to_container(cfg, resolve=True)
    got = OmegaConf.select(cfg, key)
    assert str(getattr(got, "value", got)) == str(value), (override, key, got)


SWEEPS = [
    ("hydra/launcher=local_parallel", "launcher",
     "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", {"n_jobs": 2}),
    ("hydra/launcher=slurm", "launcher",
     "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher", {"timeout_min": 60}),
    ("hydra/sweeper=optuna_search", "sweeper",
     "hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper", {"direction": "minimize"}),
]


@pytest.mark.parametrize("override,part,target,settings", SWEEPS, ids=[s[0] for s in SWEEPS])
def test_sweep_configs_compose_the_chosen_plugin(override, part, target, settings):
    default = _compose("train", hydra=True).hydra[part]._target_
    cfg = _compose("train", override, hydra=True)
    assert cfg.hydra[part]._target_ == target != default
    for k, v in settings.items():
        assert cfg.hydra[part][k] == v


@pytest.fixture(scope="module")
def tiny_data(artefacts):
    return artefacts.dataset


TINY = TINY_TRAIN[:4]


@pytest.mark.slow  # a training run each
@pytest.mark.parametrize("extra", [["trainer=debug"], ["experiment=paper_deep", "+trainer.fast_dev_run=1"],
                                   ["trainer=debug", "model.constant=false", "train.init_from_dmd=false"]])
def test_train_runs_with_each_config_at_tiny_size(tmp_path, tiny_data, extra):
    cfg = _compose("train", *TINY, f"train.data_path={tiny_data}", "trainer.enable_progress_bar=false",
                   *extra)
    out = training.train(cfg, tmp_path)
    assert out["gain"].is_file()


@pytest.mark.slow
def test_float32_training_reads_back_in_float64(tmp_path, tiny_data):
    """trainer.precision=32-true trains float32 parameters (not silently float64), and the
    design reads the best checkpoint back as a float64 model with the very same weights."""
    import torch

    from deepksoc import models
    from deepksoc.models.io import safe_torch_load

    cfg = _compose("train", *TINY, f"train.data_path={tiny_data}", "trainer=debug",
                   "trainer.precision=32-true")
    out = training.train(cfg, tmp_path)
    state = safe_torch_load(out["best"], "checkpoint")["state_dict"]
    assert {v.dtype for v in state.values() if v.is_floating_point()} == {torch.float32}
    model = models.load_model(out["best"])
    assert model.A.dtype == torch.float64
    assert torch.equal(model.A_z, state["model.A_z"].double())
    assert out["gain"].is_file()


def _run(args, tmp_path, timeout=240):
    return subprocess.run([sys.executable, "-m", "deepksoc.train", *args,
                           f"hydra.sweep.dir={tmp_path / 'multi'}", f"hydra.run.dir={tmp_path / 'run'}"],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("override,needle", [("model.latnt_dim=4", "latnt_dim"),
                                             ("model.latent_dim=abc", "model.latent_dim"),
                                             ("datamodule.batch_size=1.5", "datamodule.batch_size"),
                                             ("model.activation=swish", "model.activation"),
                                             ("trainer=tpu", "trainer/tpu")])
def test_mistyped_and_ill_typed_overrides_are_refused(override, needle):
    with pytest.raises(Exception, match=needle.replace(".", r"\.")):
        _compose("train", override)


@pytest.mark.slow
def test_an_optuna_sweep_says_which_folder_and_checkpoint_its_best_value_came_from(tmp_path,
                                                                                   tiny_data):
    proc = _run(["-m", "hydra/sweeper=optuna_search", "hydra.sweeper.n_trials=2",
                 f"train.data_path={tiny_data}", *TINY[:1], "trainer=debug",
                 "trainer.fast_dev_run=false", "+trainer.limit_train_batches=2",
                 "+trainer.limit_val_batches=2"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    optuna = yaml.safe_load((tmp_path / "multi" / "optimization_results.yaml").read_text())
    with open(tmp_path / "multi" / "sweep_summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    (best,) = [r for r in rows if r["best"] == "True"]
    assert float(best["value"]) == pytest.approx(optuna["best_value"], rel=1e-12)
    assert Path(best["checkpoint"]).is_file() and Path(best["folder"]).parent == tmp_path / "multi"


def _logged_hparams(tb_dir: Path) -> dict:
    """The hyper-parameters of the run's TensorBoard event files (its hparams view)."""
    acc = EventAccumulator(str(tb_dir))
    acc.Reload()
    content = acc.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    info = plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info
    return {k: json_format.MessageToDict(v) for k, v in info.hparams.items()}


@pytest.mark.slow
def test_parallel_sweep_with_the_joblib_launcher(tmp_path, tiny_data):
    # not fast_dev_run, which replaces the logger with a dummy (no TensorBoard files)
    proc = _run(["-m", "hydra/launcher=local_parallel", "model.latent_dim=2,3", *TINY[:1], *TINY[2:],
                 f"train.data_path={tiny_data}", "trainer=debug", "trainer.fast_dev_run=false",
                 "+trainer.limit_train_batches=2", "+trainer.limit_val_batches=2"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for job in ("0", "1"):
        run = tmp_path / "multi" / job
        assert (run / ".hydra" / "config.yaml").is_file()
        assert (run / "checkpoints" / "last.ckpt").is_file()
        assert list((run / "checkpoints").glob("*.gain.pt"))
        assert list((run / "tb").glob("events*"))
        hparams = _logged_hparams(run / "tb")
        assert hparams["choice.system"] == "paper" and hparams["choice.filter"] == "ekf"
        assert hparams["system.name"] == "paper" and hparams["trainer.max_epochs"] == 1
    # the sweep's summary: one row per job, from each job's own record, the best one marked
    with open(tmp_path / "multi" / "sweep_summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [f"model.latent_dim={d}" in r["overrides"].split() for r, d in zip(rows, (2, 3))] == [True] * 2
    assert [r["best"] for r in rows].count("True") == 1
    best = next(r for r in rows if r["best"] == "True")
    assert float(best["value"]) == min(float(r["value"]) for r in rows)
    assert float(best["value"]) == float(best["metric.val_multistep"])
    assert Path(best["checkpoint"]).is_file() and Path(best["folder"]).is_dir()


@pytest.mark.slow
def test_optuna_sweep_runs_trials(tmp_path, tiny_data):
    """On the closed-loop objective: what each trial returns is its best checkpoint's
    val_realised_cost, reported beside its prediction loss."""
    proc = _run(["-m", "hydra/sweeper=optuna_search", "hydra.sweeper.n_trials=2", *TINY,
                 f"train.data_path={tiny_data}", "trainer=debug",
                 "train.objective=val_realised_cost", "callbacks.closed_loop.n_seeds=2",
                 "callbacks.closed_loop.horizon=20"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "multi" / "optimization_results.yaml").is_file()
    with open(tmp_path / "multi" / "sweep_summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2
    for r in rows:
        assert float(r["value"]) == float(r["metric.val_realised_cost"])
        assert math.isfinite(float(r["metric.val_multistep"]))
