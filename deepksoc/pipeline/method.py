"""The method on one problem: its CE data, the DMD model and its gain, the deep Koopman model and
its gain (simulate → fit → design → train), each the problem's cached step
(:class:`~deepksoc.pipeline.problem.Problem`). The demo and the comparisons make their models
here."""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from pathlib import Path

from deepksoc import data as datasets
from deepksoc.pipeline.problem import Problem

log = logging.getLogger("deepksoc.pipeline")


def lifted_models(problem: Problem, run_dir: Path, *, deep_epochs: int,
                  data_dir: Path | None = None, dmd_out: Path | None = None,
                  simulate: Mapping | None = None, fit: Mapping | None = None,
                  train: Mapping | None = None, say: Callable[[str], None] = log.info,
                  replace: bool = True) -> dict[str, Path | None]:
    """The DMD model file and the deep checkpoint of ``problem``'s CE data.

    Args:
        run_dir: the deep model's run folder is ``run_dir/deep``.
        deep_epochs: its epochs (0: no deep model).
        data_dir: where the dataset goes (its default name; None: ``data/``).
        dmd_out: the DMD model file (None: its default name beside the dataset).
        simulate, fit, train: further settings of those steps ({dotted key: value}).
        say: where the steps are announced (the demo prints them).
        replace: clear a run folder that holds another configuration's run (else refused).
    Returns:
        {"data": dataset, "dmd": model file (gain beside it), "deep": best.ckpt (gain beside
        it) or None}.
    """
    o = problem.options
    ce = problem.filter.certainty_equivalent()
    out = None if data_dir is None else Path(data_dir) / datasets.default_path(
        problem.system.name, problem.data, ce).name
    say(f"==== {problem.filter.describe()}\n== 1/4 CE-mode training data (Fig. 1): python -m "
        f"deepksoc.simulate system={o['system']} data={o['data']} filter={o['filter']}")
    data_path = problem.dataset(out, simulate)
    say(f"{datasets.load(data_path).summary()}\n")  # what was written, said once
    say("== 2/4 linear DMD, Ψ = [η; 1] (eq. 19): python -m deepksoc.fit")
    model_path = problem.fit(data_path, out=dmd_out, settings={"overwrite": replace, **(fit or {})}
                             if dmd_out is not None else fit)
    say(f"== 3/4 LQR design, cost={o['cost']}: python -m deepksoc.design")
    problem.design(model_path, settings={"overwrite": replace})
    made = {"data": data_path, "dmd": model_path, "deep": None}
    if deep_epochs > 0:
        settings = {"trainer.max_epochs": deep_epochs, **(train or {})}
        say(f"== deep Koopman, {deep_epochs} epochs on the same data: python -m deepksoc.train "
            f"system={o['system']} data={o['data']} filter={o['filter']} "
            + " ".join(f"{k}={v}" for k, v in (train or {}).items()))
        made["deep"] = problem.train(data_path, Path(run_dir) / "deep", settings,
                                     replace=replace)["best"]
    return made
