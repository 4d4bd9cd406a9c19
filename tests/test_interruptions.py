"""Real processes killed with SIGKILL, each at a deterministic point (``DEEPKSOC_KILL_AT``,
:mod:`deepksoc._faults`): while its output file is being written (the temporary copy complete,
not yet renamed) and in the middle of its work (after the closed loops, as an epoch starts).
Every file a killed run leaves is complete or absent, and a rerun into the same place finishes
with the result of a run never interrupted: bit for bit, a resumed training run included."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from artefacts import TINY_EVAL, TINY_TRAIN

from deepksoc import _lock, data, models, policies
from deepksoc.errors import DatasetError, FolderInUseError, ModelFileError
from deepksoc.pipeline import compose, steps, training

pytestmark = pytest.mark.slow  # real processes, killed, and reruns


def _killed(step: str, args: list[str], point: str, run_dir: Path) -> None:
    """``python -m deepksoc.<step> ARGS`` with the kill point ``point``: it must die there."""
    done = subprocess.run([sys.executable, "-m", f"deepksoc.{step}", *args,
                           f"hydra.run.dir={run_dir}"], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "DEEPKSOC_KILL_AT": point,
                                            # its threads: this process's, for bitwise equality
                                            "OMP_NUM_THREADS": str(torch.get_num_threads())})
    assert done.returncode == -signal.SIGKILL, (point, done.returncode, done.stderr[-2000:])


def _parts(folder: Path) -> list[Path]:
    return list(Path(folder).rglob(".*.part"))


def _weights(ckpt: Path) -> dict:
    return torch.load(ckpt, map_location="cpu", weights_only=True)["state_dict"]


def _same_weights(a: Path, b: Path) -> None:
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys()
    for k in wa:
        # stated tolerance: bit for bit on this CPU (trainer.deterministic, noise seeded per step)
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")


# -- simulate ------------------------------------------------------------------------------

SIMULATE = ["data=many", "data.n_traj=300", "data.horizon=40", "compile=false"]


@pytest.mark.parametrize("point", ["write:d.npz", "simulate.rollouts"],
                         ids=["while writing", "mid-work"])
def test_a_killed_simulate_leaves_nothing_loadable_and_a_rerun_is_identical(tmp_path, point):
    reference, _ = steps.simulate(compose("simulate", [*SIMULATE, f"out={tmp_path / 'ref.npz'}"]))
    target = tmp_path / "out" / "d.npz"
    _killed("simulate", [*SIMULATE, f"out={target}"], point, tmp_path / "run")
    assert not target.exists()
    for part in _parts(target.parent):  # the written copy, never renamed: refused by name
        with pytest.raises(DatasetError, match="temporary file of an interrupted write"):
            data.load(part)
    assert bool(_parts(target.parent)) == point.startswith("write:")
    steps.simulate(compose("simulate", [*SIMULATE, f"out={target}"]))
    again, ref = data.load(target), data.load(reference)
    assert torch.equal(again.eta, ref.eta) and torch.equal(again.u, ref.u)


# -- fit and design ------------------------------------------------------------------------

def test_a_fit_killed_while_writing_leaves_no_model_and_a_rerun_completes(tmp_path, artefacts):
    shutil.copy(artefacts.dataset, tmp_path / "d.npz")
    model = tmp_path / "models" / "dmd-d.pt"
    _killed("fit", [f"data_path={tmp_path / 'd.npz'}"], "write:dmd-d.pt", tmp_path / "run")
    assert not model.exists() and _parts(model.parent)
    with pytest.raises(ModelFileError, match="temporary file of an interrupted write"):
        models.load_model(_parts(model.parent)[0])
    path, fitted = steps.fit(compose("fit", [f"data_path={tmp_path / 'd.npz'}"]))
    assert path == model
    torch.testing.assert_close(fitted.A, models.load_model(artefacts.dmd).A, rtol=0, atol=0)


def test_a_design_killed_while_writing_leaves_no_gain_and_a_rerun_completes(tmp_path, artefacts):
    model = shutil.copy(artefacts.dmd, tmp_path / "m.pt")
    _killed("design", [f"model_path={model}"], "write:m.gain.pt", tmp_path / "run")
    assert not (tmp_path / "m.gain.pt").exists() and _parts(tmp_path)
    with pytest.raises(ModelFileError, match="no gain beside"):
        policies.load(model)
    steps.design_gain(compose("design", [f"model_path={model}"]))
    torch.testing.assert_close(policies.load(model).K, policies.load(artefacts.dmd).K)


# -- train and search ----------------------------------------------------------------------

def _train_args(artefacts):
    return [f"train.data_path={artefacts.dataset}", *TINY_TRAIN, "trainer.max_epochs=4"]


@pytest.fixture(scope="module")
def trained_reference(artefacts, tmp_path_factory):
    """The uninterrupted run, in this process."""
    return training.train(compose("train", _train_args(artefacts)),
                          tmp_path_factory.mktemp("train-ref"))


@pytest.mark.parametrize("point", ["write:last.ckpt", "train.epoch3"],
                         ids=["while writing", "mid-work"])
def test_a_killed_training_run_resumes_to_the_weights_of_an_uninterrupted_run(
        tmp_path, artefacts, trained_reference, point):
    """Killed as it writes its first last.ckpt (none left: it starts again) or as epoch 3
    starts (epochs 1-2 checkpointed: it resumes from them), a rerun into the same folder ends
    at the reference's weights."""
    ckpts = tmp_path / "checkpoints"
    _killed("train", _train_args(artefacts), point, tmp_path)
    assert not (ckpts / "best.gain.pt").exists() and not (tmp_path / "step.json").exists()
    if point == "train.epoch3":
        assert torch.load(ckpts / "last.ckpt", weights_only=True)["epoch"] == 1
    else:
        assert not (ckpts / "last.ckpt").exists() and _parts(ckpts)
    out = training.train(compose("train", _train_args(artefacts)), tmp_path)
    _same_weights(out["last"], trained_reference["last"])
    assert out["gain"].is_file() and not _parts(ckpts)


def test_a_killed_run_resumed_by_its_checkpoint_from_elsewhere_continues_in_its_own_folder(
        tmp_path, artefacts, trained_reference):
    """train.resume=<run>/checkpoints/last.ckpt given to a run in another folder: the run
    continues where its checkpoint lives (its best checkpoint and event file carry on), ends
    at the uninterrupted run's weights, and leaves the other folder empty."""
    run, elsewhere = tmp_path / "run", tmp_path / "elsewhere"
    _killed("train", _train_args(artefacts), "train.epoch3", run)
    last = run / "checkpoints" / "last.ckpt"
    out = training.train(compose("train", [*_train_args(artefacts), f"train.resume={last}"]),
                         elsewhere)
    assert out["last"] == last and out["best"].parent == run / "checkpoints"
    _same_weights(out["last"], trained_reference["last"])
    assert out["tb_dir"] == run / "tb"
    assert not elsewhere.exists() or not any(elsewhere.iterdir())


def test_two_fresh_training_runs_end_at_the_same_weights_bit_for_bit(tmp_path, artefacts,
                                                                     trained_reference):
    """What makes training bit-reproducible (docs/reliability.md): the seed, trainer.deterministic,
    the thread count (threads:, here the step's default) and the same torch build and CPU."""
    again = training.train(compose("train", _train_args(artefacts)), tmp_path)
    _same_weights(again["last"], trained_reference["last"])
    _same_weights(again["best"], trained_reference["best"])


SEARCH = ["search.n_seeds=16", "search.window=5", "search.burn_in=2", "search.episode=20",
          "search.steps_per_epoch=2", "search.val_seeds=4", "search.val_horizon=20",
          "trainer.max_epochs=4", "trainer.enable_progress_bar=false"]


@pytest.fixture(scope="module")
def searched_reference(tmp_path_factory):
    return training.search(compose("search", [*SEARCH, "search_policy=mlp",
                                              "search_policy.width=8", "filter=ukf"]),
                           tmp_path_factory.mktemp("search-ref"))


@pytest.mark.parametrize("point", ["write:last.ckpt", "search.epoch3"],
                         ids=["while writing", "mid-work"])
def test_a_killed_policy_search_resumes_to_the_weights_of_an_uninterrupted_run(
        tmp_path, searched_reference, point):
    args = [*SEARCH, "search_policy=mlp", "search_policy.width=8", "filter=ukf"]
    _killed("search", args, point, tmp_path)
    if point == "search.epoch3":
        state = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=True)
        assert state["epoch"] == 1 and "search_loop" in state  # the carried loops are saved
    out = training.search(compose("search", args), tmp_path)
    _same_weights(out["last"], searched_reference["last"])
    assert not _parts(tmp_path / "checkpoints")


# -- evaluate ------------------------------------------------------------------------------

@pytest.mark.parametrize("point", ["write:results.csv", "evaluate.loops"],
                         ids=["while writing", "mid-work"])
@pytest.mark.parametrize("extra", [[], ["filter=ukf", "eval.posterior=pf", "eval.particles=30"],
                                   ["eval.policies=[ce_lqr,mpc]", "policy.mpc.horizon=2",
                                    "policy.mpc.iterations=1", "policy.mpc.compile=false"],
                                   ["filter=pf", "filter.particles=30"],
                                   ["eval.policies=[ce_sdre]", "+eval.models.sdre=BILINEAR_SDRE"]],
                         ids=["eKF", "UKF with the particle filter", "belief MPC",
                              "particle filter in the loop", "SDRE read-outs"])
def test_a_killed_evaluation_leaves_no_complete_looking_results_and_a_rerun_completes(
        tmp_path, artefacts, extra, point):
    if point == "write:results.csv" and extra:
        pytest.skip("the write is the same for every policy set: one case")
    extra = [a.replace("BILINEAR_SDRE", str(artefacts.bilinear_sdre)) for a in extra]
    args = [f"+eval.models.soc={artefacts.dmd}", *TINY_EVAL, "eval.n_seeds=6", "eval.horizon=20",
            "eval.allow_filter_mismatch=true", *extra]
    _killed("evaluate", args, point, tmp_path)
    assert not (tmp_path / "results.csv").exists() and not (tmp_path / "step.json").exists()
    left = _parts(tmp_path)  # the killed write's temporary copy: no loader takes it
    assert bool(left) == point.startswith("write:")
    ev, paths = steps.evaluate(compose("evaluate", args), tmp_path)
    n = len(ev.policies) * 6
    assert len(paths["results"].read_text().splitlines()) == n + 1 and _parts(tmp_path) == left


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
        "simulate": ([*SIMULATE, f"out={tmp_path / 'sim.npz'}", f"hydra.run.dir={run}"],
                     "simulate.rollouts", tmp_path / ".sim.npz.lock"),
        "fit": ([f"data_path={tmp_path / 'd.npz'}", f"hydra.run.dir={run}"], "write:dmd-d.pt",
                tmp_path / "models" / ".dmd-d.pt.lock"),
        "design": ([f"model_path={model}", f"hydra.run.dir={run}"], "write:m.gain.pt",
                   tmp_path / ".m.gain.pt.lock"),
        "train": ([*_train_args(artefacts), f"hydra.run.dir={run}"], "train.epoch3",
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


# -- the fitted value of adp ---------------------------------------------------------------

ADP_FIT = {"horizon": 4, "explore.runs": 6, "explore.scales": [1.0], "rounds": 2, "spread": 1,
           "lookahead.inputs": 7, "lookahead.nodes": 3, "lookahead.refine": 2}
_FIT_SCRIPT = ("import sys, json, logging; logging.basicConfig(level=logging.INFO); "
               "from deepksoc.pipeline.problem import Problem; "
               "Problem.named('astrom_helmersson_b05').fit_value(sys.argv[3], sys.argv[1], "
               "json.loads(sys.argv[2]))")


def _fit_value(folder, kill=None, option="adp"):
    """The fit in a fresh process of one environment: the claim is the resumption's, and a
    worker that has run hundreds of tests once fitted 1e-5 apart from a fresh process (the
    fit's argmin over inputs amplifies rounding), which no resumption explains."""

    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("DEEPKSOC_KILL_AT", None)
    if kill:
        env["DEEPKSOC_KILL_AT"] = kill
    return subprocess.run([sys.executable, "-c", _FIT_SCRIPT, str(folder), json.dumps(ADP_FIT),
                           option], capture_output=True, text=True, timeout=300, env=env)


@pytest.fixture(scope="module")
def fitted_value_reference(tmp_path_factory):
    """The uninterrupted fit of a policy option, made once per module."""
    made = {}

    def reference(option):
        if option not in made:
            folder = tmp_path_factory.mktemp(f"value-ref-{option}")
            done = _fit_value(folder, option=option)
            assert done.returncode == 0, done.stderr[-2000:]
            made[option] = torch.load(folder / "value.pt", weights_only=True)
        return made[option]
    return reference


@pytest.mark.parametrize("point, option", [("adp.row2", "adp"), ("write:value.pt", "adp"),
                                           ("adp.row2", "adp_standardised")],
                         ids=["mid-fit", "while writing", "mid-fit, the standardised grid"])
def test_a_killed_value_fit_resumes_at_its_next_row_to_the_uninterrupted_fit(
        tmp_path, fitted_value_reference, point, option):
    """Killed after its third row of the first round (kept as made) or as it writes the value
    file, a rerun into the same folder resumes from the kept rows (and a feature map's axes
    learnt from the beliefs) and ends at the fit of a run never interrupted; the kept rows are
    removed once the value is written."""
    run = tmp_path / "run"
    done = _fit_value(run, point, option)
    assert done.returncode == -signal.SIGKILL, (point, done.returncode, done.stderr[-2000:])
    assert not (run / "value.pt").exists() and list(run.glob("fit-*.pt"))
    again = _fit_value(run, option=option)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "resuming at row" in again.stderr
    torch.testing.assert_close(torch.load(run / "value.pt", weights_only=True)["theta"],
                               fitted_value_reference(option)["theta"], rtol=0, atol=0)
    assert not list(run.glob("fit-*.pt")) and not _parts(run)
