"""One fresh process per entry point: ``python -m deepksoc.<step>`` starts, runs at tiny size
and says what it wrote (the behaviour of each is tested in-process, tests/test_cli.py and
tests/test_pipeline.py; this is what only a new interpreter shows: the imports, the
``__main__`` modules, Hydra's own start-up)."""

import subprocess
import sys

import pytest
from artefacts import TINY_EVAL, TINY_SEARCH, TINY_TRAIN

from deepksoc import data

pytestmark = pytest.mark.slow  # a Python process each


def _run(step, *args, run_dir):
    done = subprocess.run([sys.executable, "-m", f"deepksoc.{step}", *args,
                           f"hydra.run.dir={run_dir}"], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


SIMULATE = ("data=many", "data.n_traj=20", "data.horizon=12")


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("smoke")


@pytest.fixture(scope="module")
def simulated(workdir):
    """What python -m deepksoc.simulate printed, writing the dataset the other steps read."""
    return _run("simulate", *SIMULATE, f"out={workdir / 'd.npz'}", run_dir=workdir / "simulate")


def test_simulate(workdir, simulated):
    assert "wrote" in simulated and data.load(workdir / "d.npz").n_traj == 20


def test_fit_design_evaluate(workdir, simulated):
    out = _run("fit", f"data_path={workdir / 'd.npz'}", run_dir=workdir / "fit")
    model = workdir / "models" / "dmd-d.pt"
    assert f"wrote {model}" in out
    out = _run("design", f"model_path={model}", run_dir=workdir / "design")
    assert "Riccati residual" in out and (workdir / "models" / "dmd-d.gain.pt").is_file()
    out = _run("evaluate", f"eval.model={model}", *TINY_EVAL, run_dir=workdir / "evaluate")
    assert "| soc_lqr |" in out and (workdir / "evaluate" / "results.csv").is_file()


def test_train(workdir, simulated):
    out = _run("train", f"train.data_path={workdir / 'd.npz'}", "trainer=debug", *TINY_TRAIN,
               run_dir=workdir / "train")
    assert "best checkpoint" in out and list((workdir / "train" / "checkpoints").glob("*.gain.pt"))


def test_search(workdir):
    out = _run("search", *TINY_SEARCH, run_dir=workdir / "search")
    assert "best checkpoint" in out and (workdir / "search" / "checkpoints" / "best.ckpt").is_file()


def test_demo_starts(workdir):
    out = _run("demo", "--cfg", "job", run_dir=workdir / "demo")
    assert "deep_epochs" in out and "filters" in out
