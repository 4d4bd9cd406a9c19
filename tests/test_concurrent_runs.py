"""Two runs into one place at once, and Ctrl-C: a real process paused (SIGSTOP) at a
deterministic point mid-work (``DEEPKSOC_PAUSE_AT``, :mod:`deepksoc._faults`) while a second
run into its folder or file is refused naming it, or while SIGINT ends it with one line of what
it kept; a lock left by a killed run is taken over. (Apart from tests/test_interruptions.py:
`make test` runs each file on one worker, so that the two workers share the subprocess tests.)"""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from artefacts import SIMULATE_LONG, TINY_EVAL, train_long

from deepksoc import _lock
from deepksoc.errors import FolderInUseError

pytestmark = pytest.mark.slow  # real processes, paused, and reruns


# -- two runs into one place at once -----------------------------------------------------

def _paused(step: str, args: list[str], point: str) -> subprocess.Popen:
    """``python -m deepksoc.<step> ARGS`` stopped (SIGSTOP) at ``point``, mid-work."""
    # Ctrl-C's default disposition in the step, whatever the suite inherited: a suite started
    # in the background of a non-interactive shell ignores SIGINT, and so would its children
    run = subprocess.Popen([sys.executable, "-m", f"deepksoc.{step}", *args],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env={**os.environ, "DEEPKSOC_PAUSE_AT": point},
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 240
    while Path(f"/proc/{run.pid}/stat").read_text().rpartition(")")[2].split()[0] != "T":
        assert run.poll() is None, run.communicate()[1][-2000:]
        assert time.monotonic() < deadline, f"{step} never reached {point}"
        time.sleep(0.1)
    return run


def _concurrent_cases(tmp_path, artefacts):
    """(step, its arguments, where the first run is caught, the lock's folder or file)."""
    shutil.copy(artefacts.dataset, tmp_path / "d.npz")
    model = shutil.copy(artefacts.dmd, tmp_path / "m.pt")
    run = tmp_path / "run"
    return {
        "simulate": ([*SIMULATE_LONG, f"out={tmp_path / 'sim.npz'}", f"hydra.run.dir={run}"],
                     "simulate.rollouts", tmp_path / ".sim.npz.lock"),
        "fit": ([f"data_path={tmp_path / 'd.npz'}", f"hydra.run.dir={run}"], "write:dmd-d.pt",
                tmp_path / "models" / ".dmd-d.pt.lock"),
        "design": ([f"model_path={model}", f"hydra.run.dir={run}"], "write:m.gain.pt",
                   tmp_path / ".m.gain.pt.lock"),
        "train": ([*train_long(artefacts), f"hydra.run.dir={run}"], "train.epoch3",
                  run / ".deepksoc.lock"),
        "evaluate": ([f"+eval.models.soc={artefacts.dmd}", *TINY_EVAL, "eval.n_seeds=6",
                      "eval.horizon=20", "eval.allow_filter_mismatch=true",
                      f"out_dir={tmp_path / 'ev'}", f"hydra.run.dir={run}"],
                     "evaluate.loops", tmp_path / "ev" / ".deepksoc.lock"),
        "benchmark": (["benchmark=astrom_helmersson_b05", "benchmark.controllers=[cautious]",
                       "benchmark.n_seeds=6", "benchmark.filters=[ekf]",
                       f"out_dir={tmp_path / 'ah'}", f"hydra.run.dir={run}"],
                      "benchmark.ekf.ce_lqr", tmp_path / "ah" / ".deepksoc.lock")}


@pytest.mark.slow  # two processes a step
@pytest.mark.parametrize("step", ["simulate", "fit", "design", "train", "evaluate", "benchmark"])
def test_a_second_run_into_the_place_a_run_is_writing_is_refused_naming_the_first(
        tmp_path, artefacts, step):
    """The first run caught mid-work, a second into the same folder (or file) exits 2 naming
    the first run's pid; the first then completes and leaves no lock; the second, rerun,
    completes (or reuses the first's result)."""
    args, point, lock = _concurrent_cases(tmp_path, artefacts)[step]
    first = _paused(step, args, point)
    try:
        assert lock.is_file()
        second = subprocess.run([sys.executable, "-m", f"deepksoc.{step}", *args],
                                capture_output=True, text=True, timeout=300)
        assert second.returncode == 2, second.stderr[-2000:]
        assert "FolderInUseError" in second.stderr
        assert f"being written by another run (pid {first.pid} on " in second.stderr
    finally:
        first.send_signal(signal.SIGCONT)
        _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err[-2000:]
    assert not lock.exists()
    again = subprocess.run([sys.executable, "-m", f"deepksoc.{step}", *args],
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]


@pytest.mark.slow  # a process a step
@pytest.mark.parametrize("step, kept", [
    ("simulate", "nothing was written"), ("evaluate", "no results were written"),
    ("train", "resumes from its last.ckpt"), ("benchmark", "resumes at the next controller")])
def test_ctrl_c_ends_a_step_with_one_line_saying_what_was_kept_and_exit_130(
        tmp_path, artefacts, step, kept):
    """Ctrl-C mid-work (SIGINT to the process caught at its pause point): no traceback, the
    step's own line of what it kept and how to go on, exit status 130."""
    args, point, _ = _concurrent_cases(tmp_path, artefacts)[step]
    run = _paused(step, args, point)
    run.send_signal(signal.SIGINT)  # pending while stopped, delivered as it continues
    run.send_signal(signal.SIGCONT)
    _, err = run.communicate(timeout=300)
    assert run.returncode == 130, err[-2000:]
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"python -m deepksoc.{step}: interrupted; ") and kept in last
    if step == "train":
        assert f"hydra.run.dir={tmp_path / 'run'}" in last


def test_a_lock_left_by_a_killed_run_is_taken_over_and_one_of_this_process_is_reentrant(
        tmp_path, caplog):
    """A lock whose process died (its file left behind) is no obstacle; within one process
    the lock nests (the demo's steps write inside folders it holds); held by another live
    process it is refused with the holder's pid."""
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; "
                               "from deepksoc import _lock; "
                               "held = _lock.held(sys.argv[1], 'hold'); held.__enter__(); "
                               "print('held', flush=True); time.sleep(600)", str(tmp_path)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderInUseError, match=rf"another run \(pid {holder.pid} on "):
            with _lock.held(tmp_path, "evaluate"):
                pass
    finally:
        holder.kill()
        holder.wait()
    assert (tmp_path / ".deepksoc.lock").is_file()  # killed: its file stays, its lock does not
    with caplog.at_level("INFO", logger="deepksoc.lock"):
        with _lock.held(tmp_path, "evaluate"):
            with _lock.held(tmp_path, "evaluate"):
                pass
            assert (tmp_path / ".deepksoc.lock").is_file()
    assert f"left by a run that ended (pid {holder.pid} on" in caplog.text
    assert not (tmp_path / ".deepksoc.lock").exists()
