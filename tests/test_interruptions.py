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
from pathlib import Path

import pytest
import torch
from artefacts import SIMULATE_LONG, TINY_EVAL, train_long

from deepksoc import data, models, policies
from deepksoc.errors import DatasetError, ModelFileError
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


@pytest.mark.parametrize("point", ["write:d.npz", "simulate.rollouts"],
                         ids=["while writing", "mid-work"])
def test_a_killed_simulate_leaves_nothing_loadable_and_a_rerun_is_identical(tmp_path, point):
    reference, _ = steps.simulate(compose("simulate", [*SIMULATE_LONG, f"out={tmp_path / 'ref.npz'}"]))
    target = tmp_path / "out" / "d.npz"
    _killed("simulate", [*SIMULATE_LONG, f"out={target}"], point, tmp_path / "run")
    assert not target.exists()
    for part in _parts(target.parent):  # the written copy, never renamed: refused by name
        with pytest.raises(DatasetError, match="temporary file of an interrupted write"):
            data.load(part)
    assert bool(_parts(target.parent)) == point.startswith("write:")
    steps.simulate(compose("simulate", [*SIMULATE_LONG, f"out={target}"]))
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


@pytest.fixture(scope="module")
def trained_reference(artefacts, tmp_path_factory):
    """The uninterrupted run, in this process."""
    return training.train(compose("train", train_long(artefacts)),
                          tmp_path_factory.mktemp("train-ref"))


@pytest.mark.parametrize("point", ["write:last.ckpt", "train.epoch3"],
                         ids=["while writing", "mid-work"])
def test_a_killed_training_run_resumes_to_the_weights_of_an_uninterrupted_run(
        tmp_path, artefacts, trained_reference, point):
    """Killed as it writes its first last.ckpt (none left: it starts again) or as epoch 3
    starts (epochs 1-2 checkpointed: it resumes from them), a rerun into the same folder ends
    at the reference's weights."""
    ckpts = tmp_path / "checkpoints"
    _killed("train", train_long(artefacts), point, tmp_path)
    assert not (ckpts / "best.gain.pt").exists() and not (tmp_path / "step.json").exists()
    if point == "train.epoch3":
        assert torch.load(ckpts / "last.ckpt", weights_only=True)["epoch"] == 1
    else:
        assert not (ckpts / "last.ckpt").exists() and _parts(ckpts)
    out = training.train(compose("train", train_long(artefacts)), tmp_path)
    _same_weights(out["last"], trained_reference["last"])
    assert out["gain"].is_file() and not _parts(ckpts)


def test_a_killed_run_resumed_by_its_checkpoint_from_elsewhere_continues_in_its_own_folder(
        tmp_path, artefacts, trained_reference):
    """train.resume=<run>/checkpoints/last.ckpt given to a run in another folder: the run
    continues where its checkpoint lives (its best checkpoint and event file carry on), ends
    at the uninterrupted run's weights, and leaves the other folder empty."""
    run, elsewhere = tmp_path / "run", tmp_path / "elsewhere"
    _killed("train", train_long(artefacts), "train.epoch3", run)
    last = run / "checkpoints" / "last.ckpt"
    out = training.train(compose("train", [*train_long(artefacts), f"train.resume={last}"]),
                         elsewhere)
    assert out["last"] == last and out["best"].parent == run / "checkpoints"
    _same_weights(out["last"], trained_reference["last"])
    assert out["tb_dir"] == run / "tb"
    assert not elsewhere.exists() or not any(elsewhere.iterdir())


def test_two_fresh_training_runs_end_at_the_same_weights_bit_for_bit(tmp_path, artefacts,
                                                                     trained_reference):
    """What makes training bit-reproducible (docs/reliability.md): the seed, trainer.deterministic,
    the thread count (threads:, here the step's default) and the same torch build and CPU."""
    again = training.train(compose("train", train_long(artefacts)), tmp_path)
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
