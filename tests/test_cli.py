"""The command lines, run in this process through their own ``main`` (Hydra's parsing, the
entries' error handling, their exit status and output): a typed error or a refused
configuration prints one block and exits with status 2, without a traceback unless asked; an
unexpected exception keeps its traceback and exits with 1; a run piped into a file shows no
progress bars and logs what it did. tests/test_cli_smoke.py starts each in a fresh process."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from artefacts import TINY_EVAL, TINY_TRAIN, run_cli

from deepksoc.pipeline import compose

# the paper plant's keys that the test's broken pendulum does not take, removed from its node
NOT_PENDULUM = ("A", "B", "initial_mean", "initial_var", "threshold")


def test_a_typed_error_is_one_block_with_status_2(tmp_path):
    code, _, err = run_cli("simulate", "data.n_traj=0", f"out={tmp_path / 'd.npz'}",
                           run_dir=tmp_path, env={"HYDRA_FULL_ERROR": "", "DEEPKSOC_VERBOSE": ""})
    assert code == 2 and "Traceback" not in err
    assert err.startswith("python -m deepksoc.simulate: ConfigError: data.n_traj must be a "
                          "positive integer")
    assert not (tmp_path / "d.npz").exists()


@pytest.mark.parametrize("step,override,needle", [
    ("simulate", "data.n_trj=3", "n_trj"),
    ("simulate", "data.n_traj=abc", "data.n_traj"),
    ("simulate", "system=nosuch", "no option 'nosuch' in the config group 'system'"),
    ("simulate", "system.procss_var=1", "did you mean system.process_var?"),
    ("evaluate", "eval.n_seeds=abc", "eval.n_seeds takes an integer, got 'abc'"),
    ("benchmark", "benchmark.n_seeds=many", "benchmark.n_seeds takes an integer, got 'many'"),
    ("train", "trainer.max_epoch=3", "did you mean trainer.max_epochs?"),
    ("fit", "model.ridg=1", "ridg"),
    ("design", "design.discount=abc", "design.discount"),
    ("design", "cost=nosuch", "no option 'nosuch' in the config group 'cost'"),
    ("evaluate", "eval.n_seed=3", "n_seed"),
    ("train", "model.latnt_dim=4", "latnt_dim"),
    ("search", "search.windw=3", "windw"),
])
def test_a_refused_configuration_exits_with_status_2_naming_the_key(tmp_path, step, override,
                                                                   needle):
    required = {"fit": ["data_path=x"], "design": ["model_path=x"]}.get(step, [])
    code, _, err = run_cli(step, override, *required, run_dir=tmp_path,
                           env={"HYDRA_FULL_ERROR": ""})
    assert code == 2 and "Traceback" not in err and needle in err, err


@pytest.mark.slow  # two fresh processes
def test_a_console_script_names_itself_and_says_how_a_users_package_is_found(tmp_path):
    """From the folder holding a user's package, ``deepksoc-simulate`` cannot import it (a
    console script does not put the current folder on the path): one block naming the command
    that was run and the fix, exit 2; a config folder that does not exist, the same."""
    package = tmp_path / "mypkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    shutil.copy(Path(__file__).with_name("custom_system.py"), package / "plants.py")
    (tmp_path / "conf" / "system").mkdir(parents=True)
    (tmp_path / "conf" / "system" / "pendulum.yaml").write_text(
        "_target_: mypkg.plants.DampedPendulum\nname: pendulum\n")
    script = Path(sys.executable).with_name("deepksoc-simulate")
    env = {**os.environ, "DEEPKSOC_CONFIG_DIR": str(tmp_path / "conf"), "HYDRA_FULL_ERROR": ""}
    env.pop("PYTHONPATH", None)
    done = subprocess.run([str(script), "system=pendulum", f"hydra.run.dir={tmp_path / 'run'}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr[-2000:]
    assert done.stderr.startswith("deepksoc-simulate: ConfigError: system: cannot build "
                                  "mypkg.plants.DampedPendulum: the module 'mypkg' cannot be "
                                  "imported")
    assert "put its folder on PYTHONPATH" in done.stderr
    env["DEEPKSOC_CONFIG_DIR"] = str(tmp_path / "nowhere")
    done = subprocess.run([str(script)], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300, env=env)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr[-2000:]
    assert done.stderr.strip() == (f"deepksoc-simulate: ConfigError: DEEPKSOC_CONFIG_DIR="
                                   f"{tmp_path / 'nowhere'}: no such folder")


def test_a_refused_run_leaves_no_folder_of_its_own_and_sweeps_share_the_steps_root(tmp_path):
    """A typed error inside the step: no run folder holding only Hydra's record and a log. Every
    step's sweeps go under its own outputs/<step>/ (tensorboard --logdir outputs/train sees
    runs and sweeps)."""
    code, _, err = run_cli("evaluate", "eval.policies=[nosuch]", run_dir=tmp_path / "run")
    assert code == 2 and "eval.policies: unknown policy 'nosuch'" in err
    assert not (tmp_path / "run").exists()
    # a folder that held an earlier run (its log) is that run's: kept, its log with it
    earlier = tmp_path / "earlier"
    (earlier / ".hydra").mkdir(parents=True)
    (earlier / "evaluate.log").write_text("an earlier run\n")
    code, _, _ = run_cli("evaluate", "eval.policies=[nosuch]", run_dir=earlier)
    assert code == 2 and (earlier / "evaluate.log").read_text().startswith("an earlier run")
    for step in ("simulate", "fit", "design", "evaluate", "train", "search"):
        hydra = compose(step, with_hydra=True).hydra
        assert hydra.run.dir.startswith(f"outputs/{step}/"), step
        assert hydra.sweep.dir.startswith(f"outputs/{step}/multirun/"), step


def test_a_required_value_left_unset_is_named(tmp_path):
    code, _, err = run_cli("fit", run_dir=tmp_path)
    assert code == 2 and "required value(s) not set: data_path" in err


def test_the_traceback_is_there_when_asked_for(tmp_path):
    code, _, err = run_cli("simulate", "data.n_traj=0", run_dir=tmp_path,
                           env={"HYDRA_FULL_ERROR": "1"})
    assert code != 0 and "Traceback" in err and "data.n_traj" in err


def test_an_unexpected_exception_keeps_its_traceback(tmp_path):
    """A system whose f raises a plain RuntimeError: a bug, not a bad input."""
    code, _, err = run_cli("simulate", *(f"~system.{k}" for k in NOT_PENDULUM),
                           "system._target_=custom_system.BrokenPendulum", "system.name=broken",
                           "data.n_traj=2", "data.horizon=2", f"out={tmp_path / 'd.npz'}",
                           run_dir=tmp_path, env={"HYDRA_FULL_ERROR": ""})
    assert code == 1 and "Traceback" in err and "RuntimeError: a bug in f" in err


@pytest.mark.slow  # four entry points, training among them
def test_a_piped_run_has_no_progress_bars_and_logs_what_it_did(tmp_path, artefacts):
    """Output to a pipe (a log file, CI): no carriage-return progress lines, no Lightning tips;
    the run folder's log says what the run did."""
    model = artefacts.dmd
    for step, args, log in (
            ("simulate", ["data.n_traj=2", "data.horizon=5", f"out={tmp_path / 'd.npz'}"],
             "simulate.log"),
            ("design", [f"model_path={model}", f"out={tmp_path / 'g.gain.pt'}"], "design.log"),
            ("evaluate", [f"eval.model={model}", *TINY_EVAL], "evaluate.log"),
            ("train", [f"train.data_path={artefacts.dataset}", "trainer.max_epochs=2",
                       *TINY_TRAIN], "train.log")):
        code, out, err = run_cli(step, *args, run_dir=tmp_path / step)
        assert code == 0, err[-2000:]
        assert "\r" not in out + err, step
        assert "Tip:" not in out + err and "LeafSpec" not in err
        text = (tmp_path / step / log).read_text()
        assert "wrote" in text or "best checkpoint" in text, (step, text)
    assert "2 trajectories x 5 steps" in (tmp_path / "simulate" / "simulate.log").read_text()
    assert "epoch 2/2" in (tmp_path / "train" / "train.log").read_text()


@pytest.mark.parametrize("step", ["simulate", "fit", "design", "train", "evaluate", "search", "demo"])
def test_help_lists_the_groups_with_the_chosen_option_and_the_config(tmp_path, step):
    code, out, err = run_cli(step, "--help", run_dir=tmp_path)
    assert code == 0, err
    assert out.startswith(f"python -m deepksoc.{step} [KEY=VALUE ...]")
    assert "Config groups" in out and f"conf/{step}.yaml" in out and "--hydra-help" in out
    assert "``" not in out and ":func:" not in out
    assert not any(tmp_path.iterdir()), "--help ran the step"


def test_help_shows_an_override_and_refuses_a_bad_one(tmp_path):
    code, out, _ = run_cli("evaluate", "--help", "filter=ukf", "eval.n_seeds=7", run_dir=tmp_path)
    assert code == 0 and "filter: ekf, pf, [ukf]" in out and "n_seeds: 7" in out
    code, _, err = run_cli("evaluate", "--help", "eval.n_seed=7", run_dir=tmp_path)
    assert code == 2 and "did you mean eval.n_seeds" in err


def test_the_light_commands_import_neither_lightning_nor_the_compiler():
    """python -m deepksoc.fit/design/simulate/evaluate --help start in ~2.5 s (docs/speed.md):
    Lightning (3 s of import) and inductor load only where a step needs them — the benchmark's
    too, whose cached rerun of a problem reads its rows and trains nothing."""
    code = ("import sys, deepksoc.cli.fit, deepksoc.cli.design, deepksoc.cli.simulate, "
            "deepksoc.cli.evaluate, deepksoc.cli.benchmark, deepksoc.benchmark; "
            "heavy = [m for m in ('lightning', 'torch._inductor', 'scipy.stats', "
            "'matplotlib.pyplot') if m in sys.modules]; print(heavy)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "[]"
