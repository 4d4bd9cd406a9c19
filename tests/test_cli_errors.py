"""On the command line a typed error or a refused configuration prints one block and exits
with status 2, without a traceback unless asked; an unexpected exception keeps its traceback."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from deepksoc import config

pytestmark = pytest.mark.slow  # each case starts a Python process

TESTS = Path(__file__).resolve().parent


def _run(tmp_path, *args, env=None):
    return subprocess.run([sys.executable, "-m", "deepksoc.simulate", *args,
                           f"hydra.run.dir={tmp_path / 'run'}", f"out={tmp_path / 'd.npz'}"],
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})


def test_a_typed_error_is_one_block_with_status_2(tmp_path):
    done = _run(tmp_path, "data.n_traj=0", env={"HYDRA_FULL_ERROR": "", "DEEPKSOC_VERBOSE": ""})
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert "python -m deepksoc.simulate: ConfigError: data.n_traj must be a positive integer" in done.stderr


def test_a_mistyped_key_is_refused_with_status_2(tmp_path):
    done = _run(tmp_path, "data.n_trj=3", env={"HYDRA_FULL_ERROR": ""})
    assert done.returncode == 2 and "Traceback" not in done.stderr and "n_trj" in done.stderr


def test_the_traceback_is_there_when_asked_for(tmp_path):
    done = _run(tmp_path, "data.n_traj=0", env={"HYDRA_FULL_ERROR": "1"})
    assert done.returncode != 0 and "Traceback" in done.stderr and "data.n_traj" in done.stderr


def test_an_unexpected_exception_keeps_its_traceback(tmp_path):
    """A system whose f raises a plain RuntimeError: a bug, not a bad input."""
    conf = tmp_path / "conf"
    shutil.copytree(config.config_dir(), conf)
    (conf / "system" / "broken.yaml").write_text("_target_: custom_system.BrokenPendulum\n"
                                                  "name: broken\n")
    env = {"DEEPKSOC_CONFIG_DIR": str(conf), "HYDRA_FULL_ERROR": "",
           "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    done = _run(tmp_path, "system=broken", "data.n_traj=2", "data.horizon=2", env=env)
    assert done.returncode == 1 and "Traceback" in done.stderr
    assert "RuntimeError: a bug in f" in done.stderr
