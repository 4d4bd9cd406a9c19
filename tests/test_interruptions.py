"""Real processes killed with SIGKILL at seeded random points (and at the moment a file is
being written): every file they leave is complete or absent, and a rerun finishes with
the same result as a run never interrupted."""

import csv
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from deepksoc import data
from deepksoc.cli import simulate as simulate_cli
from deepksoc.config import compose
from deepksoc.errors import DatasetError

pytestmark = pytest.mark.slow  # real processes, killed and rerun: make test-fast leaves them out

KILLS = 3  # kill points per entry point: one when its output starts being written, two at random


def _python_m(module, *overrides):
    return [sys.executable, "-m", module, *overrides]


def _run(cmd, timeout=300):
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def _kill_at(cmd, ready, delay: float, timeout: float = 120.0) -> bool:
    """Start ``cmd``; once ``ready()`` holds (or at once when it is None), wait ``delay`` s and
    SIGKILL it. Returns whether the process was killed before it finished on its own."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    start = time.monotonic()
    try:
        while ready is not None and not ready():
            if proc.poll() is not None:
                return False
            if time.monotonic() - start > timeout:
                raise AssertionError(f"{cmd}: never reached its kill point")
            time.sleep(0.005)
        time.sleep(delay)
        if proc.poll() is not None:
            return False
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        return True
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _parts(folder: Path):
    return list(folder.glob(".*.part"))


# --- simulate ---------------------------------------------------------------------------

@pytest.mark.parametrize("filt", ["ekf", "ukf"])
def test_killed_simulate_leaves_nothing_loadable_and_a_rerun_is_identical(tmp_path, filt):
    args = ["data=many", "data.n_traj=2000", "data.horizon=200", "compile=false", f"filter={filt}",
            f"hydra.run.dir={tmp_path / 'hydra'}"]
    ref = tmp_path / "ref.npz"
    t0 = time.monotonic()
    _run(_python_m("deepksoc.simulate", *args, f"out={ref}"))
    duration = time.monotonic() - t0
    reference = data.load(ref)
    rng = random.Random(0)
    target = tmp_path / "out" / "d.npz"
    killed = 0
    for i in range(KILLS):
        ready = (lambda: bool(_parts(target.parent))) if i == 0 else None
        delay = 0.0 if i == 0 else rng.uniform(0.3, 1.0) * duration
        killed += _kill_at(_python_m("deepksoc.simulate", *args, f"out={target}"), ready, delay)
        if target.exists():  # only a complete file may be there
            ds = data.load(target)
            assert torch.equal(ds.eta, reference.eta)
            target.unlink()
        for part in _parts(target.parent):
            with pytest.raises(DatasetError):
                data.load(part)
            part.unlink()
    print(f"simulate: {killed} of {KILLS} kills landed before the process finished")
    assert killed >= 1
    _run(_python_m("deepksoc.simulate", *args, f"out={target}"))
    again = data.load(target)
    assert torch.equal(again.eta, reference.eta) and torch.equal(again.u, reference.u)


# --- train ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def train_data(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "d.npz"
    simulate_cli.generate(compose("simulate", ["data=many", "data.n_traj=200", "data.horizon=30",
                                                "compile=false", f"out={path}"]))
    return path


def _train_args(data_path, run_dir, *extra):
    return ["model.horizon=5", "model.latent_dim=4", "model.width=16", "trainer.max_epochs=4",
            "trainer.enable_progress_bar=false", "datamodule.batch_size=64",
            f"train.data_path={data_path}", f"hydra.run.dir={run_dir}", *extra]


def _weights(ckpt: Path) -> dict:
    return torch.load(ckpt, map_location="cpu", weights_only=True)["state_dict"]


def test_killed_training_resumes_to_the_weights_of_an_uninterrupted_run(tmp_path, train_data):
    ref_dir = tmp_path / "ref"
    _run(_python_m("deepksoc.train", *_train_args(train_data, ref_dir)))
    reference = _weights(ref_dir / "checkpoints" / "last.ckpt")
    rng = random.Random(1)
    run_dir = tmp_path / "run"
    last = run_dir / "checkpoints" / "last.ckpt"
    killed = _kill_at(_python_m("deepksoc.train", *_train_args(train_data, run_dir)),
                      last.is_file, rng.uniform(0.1, 0.5))
    assert killed, "training finished before the kill: make the epochs longer"
    assert not (run_dir / "checkpoints" / "best.gain.pt").exists()
    state = torch.load(last, map_location="cpu", weights_only=True)  # complete, or absent
    assert state["epoch"] < 3  # killed before the last epoch ended
    _run(_python_m("deepksoc.train", *_train_args(train_data, run_dir, f"train.resume={last}")))
    resumed = _weights(last)
    assert resumed.keys() == reference.keys()
    for k in reference:
        # stated tolerance: bit-for-bit on this CPU with trainer.deterministic=true
        torch.testing.assert_close(resumed[k], reference[k], rtol=0, atol=1e-12, msg=k)
    assert (run_dir / "checkpoints" / "best.gain.pt").is_file()
    assert not _parts(run_dir / "checkpoints")


# --- search -----------------------------------------------------------------------------

def _search_args(run_dir, *extra):
    return ["search.n_seeds=64", "search.window=20", "search.burn_in=5", "search.episode=60",
            "search.steps_per_epoch=6", "search.val_seeds=16", "search.val_horizon=100",
            "trainer.max_epochs=4", "trainer.enable_progress_bar=false",
            f"hydra.run.dir={run_dir}", *extra]


@pytest.mark.parametrize("extra", [[], ["policy=mlp", "policy.width=8", "filter=ukf"]],
                         ids=["affine, eKF", "MLP, UKF"])
def test_killed_policy_search_resumes_to_the_weights_of_an_uninterrupted_run(tmp_path, extra):
    ref_dir = tmp_path / "ref"
    _run(_python_m("deepksoc.search", *_search_args(ref_dir, *extra)))
    reference = _weights(ref_dir / "checkpoints" / "last.ckpt")
    rng = random.Random(2)
    run_dir = tmp_path / "run"
    last = run_dir / "checkpoints" / "last.ckpt"
    killed = _kill_at(_python_m("deepksoc.search", *_search_args(run_dir, *extra)),
                      last.is_file, rng.uniform(0.1, 0.5))
    assert killed, "the search finished before the kill: make the epochs longer"
    state = torch.load(last, map_location="cpu", weights_only=True)  # complete, or absent
    assert state["epoch"] < 3 and "search_loop" in state  # the carried loops are saved
    _run(_python_m("deepksoc.search", *_search_args(run_dir, *extra, f"search.resume={last}")))
    resumed = _weights(last)
    assert resumed.keys() == reference.keys()
    for k in reference:
        # stated tolerance: bit-for-bit on this CPU (noise seeded per optimiser step)
        torch.testing.assert_close(resumed[k], reference[k], rtol=0, atol=1e-12, msg=k)
    assert not _parts(run_dir / "checkpoints")


# --- evaluate ---------------------------------------------------------------------------

@pytest.mark.parametrize("extra", [[], ["filter=ukf", "eval.posterior=pf", "eval.particles=50"],
                                   ["eval.policies=[ce_lqr,mpc]", "mpc.horizon=2", "mpc.iterations=1"],
                                   ["filter=pf", "filter.particles=50"]],
                         ids=["eKF", "UKF with the particle filter", "belief MPC",
                              "particle filter in the loop"])
def test_killed_evaluation_leaves_no_complete_looking_results_and_a_rerun_completes(tmp_path, extra):
    out = tmp_path / "eval"
    args = ["eval.n_seeds=300", "eval.horizon=300", "eval.progress=false", "compile=false",
            f"out_dir={out}", f"hydra.run.dir={tmp_path / 'hydra'}", *extra]
    t0 = time.monotonic()
    _run(_python_m("deepksoc.evaluate", *args))
    duration = time.monotonic() - t0
    results = out / "results.csv"
    with open(results) as fh:
        n_rows = len(list(csv.DictReader(fh)))
    assert n_rows == 300 * 2
    rng = random.Random(2)
    killed = 0
    for i in range(KILLS):
        ready = (lambda: bool(_parts(out))) if i == 0 else None
        delay = 0.0 if i == 0 else rng.uniform(0.3, 0.9) * duration
        killed += _kill_at(_python_m("deepksoc.evaluate", *args), ready, delay)
        # the finished run's results.csv is removed when a new run starts; a killed run
        # leaves none, or (killed after its final rename) a complete one
        if results.exists():
            with open(results) as fh:
                assert len(list(csv.DictReader(fh))) == n_rows
        for part in _parts(out):
            part.unlink()
    print(f"evaluate: {killed} of {KILLS} kills landed before the process finished")
    assert killed >= 1
    _run(_python_m("deepksoc.evaluate", *args))
    with open(results) as fh:
        assert len(list(csv.DictReader(fh))) == n_rows
