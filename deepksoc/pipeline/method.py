"""The method on one system and one filter: its CE data, the DMD model and its gain, the deep
Koopman model and its gain (simulate → fit → design → train), each step composed as its command
line would be and cached (:mod:`deepksoc.pipeline.steps`, :mod:`deepksoc.pipeline.training`).
The demo, the comparison scripts and the tests' fixtures all make their models here."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path

from deepksoc import data as datasets
from deepksoc import filters
from deepksoc.pipeline import compose, steps, training

log = logging.getLogger("deepksoc.pipeline")


def lifted_models(system: str, filter: str, run_dir: Path, *, data: str, deep_epochs: int,
                  cost: str = "paper", data_dir: Path | None = None, simulate: Sequence[str] = (),
                  fit: Sequence[str] = (), train: Sequence[str] = (),
                  say: Callable[[str], None] = log.info,
                  replace: bool = True) -> dict[str, Path | None]:
    """The DMD model file and the deep checkpoint of ``filter``'s CE data on ``system``.

    Args:
        system, filter, data, cost: the options of those config groups (``system=paper``, ...).
        run_dir: the deep model's run folder is ``run_dir/deep``.
        deep_epochs: its epochs (0: no deep model).
        data_dir: where the dataset goes (its default name; None: ``data/``).
        simulate, fit, train: further overrides of those steps' configs.
        say: where the steps are announced (the demo prints them).
        replace: clear a run folder that holds another configuration's run (else refused).
    Returns:
        {"data": dataset, "dmd": model file (gain beside it), "deep": best.ckpt (gain beside
        it) or None}.
    """
    label = filters.build(filter).describe()
    sim = compose("simulate", [f"system={system}", f"data={data}", f"filter={filter}", *simulate])
    if data_dir is not None:
        sim.out = str(Path(data_dir) / datasets.default_path(
            sim.system.name, sim.data, filters.build(sim.filter)).name)
    say(f"==== {label}\n== 1/4 CE-mode training data (Fig. 1): python -m deepksoc.simulate "
        f"system={system} data={data} filter={filter}")
    data_path, ds = steps.simulate(sim)
    say(f"{ds.summary()}\n")  # what was written, each step logs itself: said once

    say("== 2/4 linear DMD, Ψ = [η; 1] (eq. 19): python -m deepksoc.fit")
    model_path, _ = steps.fit(compose("fit", [f"system={system}", f"data_path={data_path}",
                                              *fit]))

    say(f"== 3/4 LQR design, cost={cost}: python -m deepksoc.design")
    steps.design_gain(compose("design", [f"system={system}", f"model_path={model_path}",
                                         f"cost={cost}", f"overwrite={str(replace).lower()}"]))
    out = {"data": data_path, "dmd": model_path, "deep": None}
    if deep_epochs > 0:
        say(f"== deep Koopman, {deep_epochs} epochs on the same data: python -m deepksoc.train "
            f"system={system} data={data} filter={filter} {' '.join(train)}".rstrip())
        trained = training.train(compose("train", [
            f"system={system}", f"data={data}", f"train.data_path={data_path}",
            f"filter={filter}", f"trainer.max_epochs={deep_epochs}",
            "trainer.enable_progress_bar=false", f"cost={cost}", *train]),
            Path(run_dir) / "deep", replace=replace)
        out["deep"] = trained["best"]
    return out
