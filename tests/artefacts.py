"""Files the tests read, made by the pipeline's own steps on first use, once per session: tiny
CE datasets of each filter, DMD models with their gains, a one-epoch deep checkpoint and a
policy-search checkpoint (``tests/conftest.py``'s ``artefacts`` fixture; the bad-input
catalogue's workspace builds on it)."""

from functools import cached_property
from pathlib import Path

# tiny sizes every end-to-end test shares: settings of each step ({dotted key: value}), which
# the artefacts hand to the problem's steps, and the same as command-line overrides for the tests
# that compose a step's config as its command line would
DATA = {"data.n_traj": 20, "data.horizon": 12, "compile": False}
TRAIN = {"model.horizon": 3, "model.latent_dim": 2, "model.width": 4, "datamodule.batch_size": 32,
         "trainer.enable_progress_bar": False, "callbacks.closed_loop.n_seeds": 2,
         "callbacks.closed_loop.horizon": 20}
SEARCH = {"search.n_seeds": 8, "search.window": 3, "search.burn_in": 0, "search.episode": 6,
          "search.steps_per_epoch": 1, "search.val_seeds": 2, "search.val_horizon": 5,
          "trainer.max_epochs": 1, "trainer.enable_progress_bar": False}
EVAL = {"eval.n_seeds": 2, "eval.horizon": 5, "eval.progress": False, "compile": False}


def overrides(settings: dict) -> list[str]:
    """``settings`` as command-line overrides."""
    return [f"{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in settings.items()]


TINY_DATA, TINY_TRAIN, TINY_SEARCH, TINY_EVAL = map(overrides, (DATA, TRAIN, SEARCH, EVAL))

# the subprocess tests' runs (tests/test_interruptions.py, tests/test_concurrent_runs.py): long
# enough to be caught mid-work
SIMULATE_LONG = ["data=many", "data.n_traj=300", "data.horizon=40", "compile=false"]


def train_long(artefacts) -> list[str]:
    return [f"train.data_path={artefacts.dataset}", *TINY_TRAIN, "trainer.max_epochs=4"]


class Artefacts:
    """Files the tests read, made by a problem's own steps on first use, once per session."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def path(self, name: str) -> Path:
        return self.root / name

    @staticmethod
    def problem(system: str = "paper", filter: str = "ekf"):
        """The tests' problem: the system's options, the CE data of ``data=many``."""
        from deepksoc.pipeline.problem import Problem

        return Problem.of(system, filter=filter, data="many")

    def _dataset(self, name: str, system: str = "paper", filter: str = "ekf") -> Path:
        return self.problem(system, filter).dataset(self.path(name), DATA)

    def _model_with_gain(self, dataset: Path, name: str, system: str = "paper", *,
                         model: str = "dmd", design: dict | None = None) -> Path:
        problem = self.problem(system)
        path = problem.fit(dataset, model=model, out=self.path(name))
        problem.design(path, readout=(design or {}).pop("design.readout", "lqr"), settings=design)
        return path

    @cached_property
    def dataset(self) -> Path:
        """The paper's plant, eKF, 20 trajectories x 12 steps."""
        return self._dataset("paper.npz")

    @cached_property
    def ukf_dataset(self) -> Path:
        return self._dataset("paper-ukf.npz", filter="ukf")

    @cached_property
    def linear_dataset(self) -> Path:
        return self._dataset("linear.npz", system="linear")

    @cached_property
    def dmd(self) -> Path:
        """Ψ = [η; 1] fitted to :attr:`dataset`, its gain (cost=paper) beside it."""
        return self._model_with_gain(self.dataset, "dmd.pt")

    @cached_property
    def bilinear_sdre(self) -> Path:
        """A bilinear DMD model fitted to :attr:`dataset`, its SDRE read-out beside it."""
        return self._model_with_gain(self.dataset, "bilinear.pt", model="bilinear_dmd",
                                     design={"design.readout": "sdre"})

    @cached_property
    def ukf_dmd(self) -> Path:
        return self._model_with_gain(self.ukf_dataset, "ukf-dmd.pt")

    @cached_property
    def linear_dmd(self) -> Path:
        return self._model_with_gain(self.linear_dataset, "linear-dmd.pt", "linear")

    @cached_property
    def deep(self) -> dict:
        """One epoch of deep training on :attr:`dataset`: the train step's result (best,
        gain, last, tb_dir, ...)."""
        return self.problem().train(self.dataset, self.path("deep"),
                                    {**TRAIN, "trainer.max_epochs": 1}, replace=False)

    @cached_property
    def searched(self) -> Path:
        """best.ckpt of a tiny policy search with the eKF."""
        from deepksoc.pipeline import training

        return training.search(self.problem().config("search", SEARCH),
                               self.path("searched"))["best"]


def run_cli(step: str, *overrides: str, run_dir: Path, env: dict | None = None):
    """``python -m deepksoc.<step> OVERRIDES`` in this process, through the command line's own
    ``main`` (Hydra's argument parsing, the entry's error handling and exit status): returns
    (exit status, stdout, stderr). ``env``: variables set for the run."""
    import contextlib
    import importlib
    import io
    import os
    import sys
    import traceback

    main = importlib.import_module(f"deepksoc.cli.{step}").main
    argv, saved_env = sys.argv, {k: os.environ.get(k) for k in (env or {})}
    out, err, code = io.StringIO(), io.StringIO(), 0
    sys.argv = [f"deepksoc.{step}", *overrides, f"hydra.run.dir={run_dir}"]
    os.environ.update(env or {})
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main()
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 1
            except Exception:  # noqa: BLE001 - what the interpreter does with one at top level
                traceback.print_exc()
                code = 1
    finally:
        sys.argv = argv
        for k, v in saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return code, out.getvalue(), err.getvalue()
