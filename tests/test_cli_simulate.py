import subprocess
import sys

import pytest
import torch
from hydra import compose, initialize_config_dir

from deepksoc import data
from deepksoc.cli import simulate as cli
from deepksoc.config import config_dir
from deepksoc.errors import ConfigError


def _cfg(*overrides):
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        return compose(config_name="simulate", overrides=list(overrides))


@pytest.mark.parametrize("data_group", ["paper", "many"])
def test_generate_writes_a_loadable_dataset(tmp_path, data_group):
    out = tmp_path / "d.npz"
    cfg = _cfg(f"data={data_group}", "data.n_traj=3", "data.horizon=7", f"out={out}")
    path, ds = cli.generate(cfg)
    assert path == out
    assert ds.eta.shape == (3, 8, 9) and ds.u.shape == (3, 7, 1)
    assert ds.meta["system"]["name"] == "paper"
    assert ds.meta["data"]["n_traj"] == 3 and ds.meta["seed"] == 0


def test_same_seed_same_dataset_bit_for_bit(tmp_path):
    a, _ = cli.generate(_cfg("data.n_traj=4", "data.horizon=9", f"out={tmp_path / 'a.npz'}"))
    b, _ = cli.generate(_cfg("data.n_traj=4", "data.horizon=9", f"out={tmp_path / 'b.npz'}"))
    c, _ = cli.generate(_cfg("data.n_traj=4", "data.horizon=9", "data.seed=1",
                             f"out={tmp_path / 'c.npz'}"))
    da, db, dc = data.load(a), data.load(b), data.load(c)
    assert torch.equal(da.eta, db.eta) and torch.equal(da.u, db.u)
    assert not torch.equal(da.eta, dc.eta)


def test_linear_system_through_the_cli(tmp_path):
    _, ds = cli.generate(_cfg("system=linear", "data.n_traj=2", "data.horizon=5",
                              f"out={tmp_path / 'l.npz'}"))
    assert ds.eta.shape == (2, 6, 5)


def test_bad_values_are_refused_with_the_key(tmp_path):
    with pytest.raises(ConfigError, match="data.n_traj"):
        cli.generate(_cfg("data.n_traj=0", f"out={tmp_path / 'x.npz'}"))
    with pytest.raises(ConfigError, match="data.seed"):
        cli.generate(_cfg("data.seed=-3", f"out={tmp_path / 'x.npz'}"))
    with pytest.raises(ConfigError, match="std"):
        cli.generate(_cfg("data.input.std=-1", f"out={tmp_path / 'x.npz'}"))
    assert not (tmp_path / "x.npz").exists()


@pytest.mark.slow
@pytest.mark.parametrize("override,needle", [
    ("data.n_trj=3", "n_trj"),
    ("data.n_traj=abc", "data.n_traj"),
    ("system=nosuch", "system/nosuch"),
    ("system.procss_var=1", "procss_var"),
])
def test_cli_refuses_mistyped_overrides(tmp_path, override, needle):
    proc = subprocess.run(
        [sys.executable, "-m", "deepksoc.simulate", override, f"out={tmp_path / 'x.npz'}",
         f"hydra.run.dir={tmp_path / 'run'}"],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert needle in proc.stderr + proc.stdout
    assert not (tmp_path / "x.npz").exists()


@pytest.mark.slow
def test_cli_end_to_end(tmp_path):
    out = tmp_path / "d.npz"
    proc = subprocess.run(
        [sys.executable, "-m", "deepksoc.simulate", "data.n_traj=2", "data.horizon=5",
         f"out={out}", f"hydra.run.dir={tmp_path / 'run'}"],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "wrote" in proc.stdout and data.load(out).n_traj == 2
    # the run folder's log says what the run did
    text = (tmp_path / "run" / "simulate.log").read_text()
    assert "2 trajectories x 5 steps" in text and f"wrote {out}" in text


@pytest.mark.slow
def test_a_piped_run_has_no_progress_bars_and_logs_what_it_did(tmp_path):
    """Output to a pipe (a log file, CI): no carriage-return progress lines, no Lightning tips."""
    from deepksoc.cli import fit as fit_cli
    from deepksoc.config import compose

    data_path, _ = cli.generate(compose("simulate", [
        "data=many", "data.n_traj=12", "data.horizon=12", f"out={tmp_path / 'd.npz'}"]))
    model, _ = fit_cli.fit(compose("fit", [f"data_path={data_path}"]))
    for module, args, log in (
            ("deepksoc.design", [f"model_path={model}"], "design.log"),
            ("deepksoc.evaluate", [f"eval.model={model}", "eval.n_seeds=2", "eval.horizon=30"],
             "evaluate.log"),
            ("deepksoc.train", [f"train.data_path={data_path}", "trainer.max_epochs=2",
                                "model.horizon=4", "model.latent_dim=2", "model.width=8"],
             "train.log")):
        proc = subprocess.run([sys.executable, "-m", module, *args,
                               f"hydra.run.dir={tmp_path / module}"],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "\r" not in proc.stdout + proc.stderr, module
        assert "Tip:" not in proc.stdout + proc.stderr and "LeafSpec" not in proc.stderr
        text = (tmp_path / module / log).read_text()
        assert "wrote" in text or "best checkpoint" in text, (module, text)
    assert "epoch 2/2" in (tmp_path / "deepksoc.train" / "train.log").read_text()
