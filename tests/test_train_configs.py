"""Every config in conf/ composes, and the training entry runs with it at tiny sizes."""

import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from deepksoc.cli import simulate as simulate_cli
from deepksoc.cli import train as train_cli
from deepksoc.config import config_dir


def _compose(name, *overrides, hydra=False):
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides), return_hydra_config=hydra)


GROUP_OVERRIDES = {
    "simulate": ["data=paper", "data=many", "system=linear"],
    "fit": ["model=dmd"],
    "design": ["design=paper", "design=reference"],
    "evaluate": ["eval=default", "system=linear"],
    "train": ["trainer=cpu", "trainer=gpu", "trainer=debug", "experiment=paper_deep",
              "logger=tensorboard", "design=reference"],
}


@pytest.mark.parametrize("name,override",
                         [(n, o) for n, opts in GROUP_OVERRIDES.items() for o in opts])
def test_every_config_composes(name, override):
    extra = {"fit": ["data_path=x"], "design": ["model_path=x"]}.get(name, [])
    cfg = _compose(name, override, *extra)
    OmegaConf.to_container(cfg, resolve=True)


@pytest.mark.parametrize("override", ["hydra/launcher=local_parallel", "hydra/launcher=slurm",
                                      "hydra/sweeper=optuna_search"])
def test_sweep_configs_compose(override):
    cfg = _compose("train", override, hydra=True)
    assert cfg.hydra.launcher or cfg.hydra.sweeper


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    path = tmp_path_factory.mktemp("d") / "d.npz"
    simulate_cli.generate(_compose("simulate", "data=many", "data.n_traj=12", "data.horizon=12",
                                   f"out={path}"))
    return path


TINY = ["model.horizon=4", "model.latent_dim=2", "model.width=8", "train.batch_size=32"]


@pytest.mark.parametrize("extra", [["trainer=debug"], ["experiment=paper_deep", "trainer.fast_dev_run=1"],
                                   ["trainer=debug", "model.constant=false", "model.init_from_dmd=false"]])
def test_train_runs_with_each_config_at_tiny_size(tmp_path, tiny_data, extra):
    cfg = _compose("train", *TINY, f"train.data_path={tiny_data}", "trainer.enable_progress_bar=false",
                   *extra)
    out = train_cli.train(cfg, run_dir=tmp_path)
    assert out["gain"].is_file()


def test_float32_training_reads_back_in_float64(tmp_path, tiny_data):
    """trainer.precision=32-true trains float32 parameters (not silently float64), and the
    design reads the best checkpoint back as a float64 model with the very same weights."""
    import torch

    from deepksoc import models
    from deepksoc.models.io import safe_torch_load

    cfg = _compose("train", *TINY, f"train.data_path={tiny_data}", "trainer=debug",
                   "trainer.precision=32-true")
    out = train_cli.train(cfg, run_dir=tmp_path)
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
                                             ("train.batch_size=1.5", "train.batch_size"),
                                             ("trainer=tpu", "trainer/tpu")])
def test_mistyped_and_ill_typed_overrides_are_refused(override, needle):
    with pytest.raises(Exception, match=needle.replace(".", r"\.")):
        _compose("train", override)


def test_the_cli_refuses_a_mistyped_override_at_start(tmp_path):
    proc = _run(["model.latnt_dim=4"], tmp_path)
    assert proc.returncode != 0 and "latnt_dim" in proc.stderr + proc.stdout


def test_parallel_sweep_with_the_joblib_launcher(tmp_path, tiny_data):
    proc = _run(["-m", "hydra/launcher=local_parallel", "model.latent_dim=2,3", *TINY[:1], *TINY[2:],
                 f"train.data_path={tiny_data}", "trainer=debug"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for job in ("0", "1"):
        run = tmp_path / "multi" / job
        assert (run / ".hydra" / "config.yaml").is_file()
        assert (run / "checkpoints" / "last.ckpt").is_file()
        assert list((run / "checkpoints").glob("*.gain.pt"))
        assert list((run / "tb").glob("events*"))


def test_optuna_sweep_runs_trials(tmp_path, tiny_data):
    proc = _run(["-m", "hydra/sweeper=optuna_search", "hydra.sweeper.n_trials=2", *TINY,
                 f"train.data_path={tiny_data}", "trainer=debug"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "multi" / "optimization_results.yaml").is_file()
