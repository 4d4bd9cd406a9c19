"""The method's controllers on one problem, each of their models, tunings and searches made once
through the problem's cached steps (:class:`~deepksoc.pipeline.problem.Problem`), so that a
killed comparison picks up where it stopped; the benchmark and the comparison scripts take them
from here:

* :func:`lifted` — the DMD model and the deep model of the problem's CE data;
* :func:`controllers` — CE-LQR, SOC-LQR of both (the uncertainty weight w tuned on validation
  seeds), the policy searches (affine, MLP) and full information;
* :func:`readout_models` — the linear and the bilinear DMD and eDMD (and deep) models under
  every read-out, and the policy searches, as files.

One name per controller: ``soc_lqr_<model>`` for the LQR read-out of a model linear in u
(``dmd``, ``edmd``, ``deep``), ``soc_<model>_<readout>`` for the read-outs of a bilinear one
(``bilinear``, ``edmd_bilinear``, ``deep_bilinear``), ``search_<class>`` for a searched policy.
"""

from __future__ import annotations

import logging
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from deepksoc import config, models, policies
from deepksoc.errors import ConfigError, DesignError
from deepksoc.pipeline.method import lifted_models
from deepksoc.pipeline.problem import Problem

log = logging.getLogger("deepksoc.pipeline")

SEARCHES = ("affine", "mlp")
READOUTS = ("lqr", "sdre", "ilqr", "finite_horizon")
DEEP_BILINEAR_READOUTS = ("lqr", "sdre", "ilqr")


def problem_for(system: str, filter: str = "ekf") -> Problem:
    """The comparisons' problem of ``system``: its benchmark problem where it has one
    (``conf/benchmark/<system>.yaml``: the paper's fits its models on ``data=many``, which the
    deep model's windows can split), else the system's own options (:meth:`Problem.of`)."""
    if config.config_file(f"benchmark/{system}.yaml") is not None:
        return Problem.named(system, filter=filter)
    return Problem.of(system, filter=filter)


def lifted(problem: Problem, out: Path, *, deep_epochs: int, n_traj: int | None) -> dict:
    """The DMD model file (Ψ = [η; 1] with the ridge the deep model's DMD start uses: in the
    light-dark data Σ stays diagonal, so one coordinate of η is identically zero) and the deep
    checkpoint of the problem's CE data."""
    return lifted_models(problem, out, deep_epochs=deep_epochs,
                         dmd_out=out / "dmd.pt", fit={"model.ridge": models.WELL_POSED_RIDGE},
                         simulate={"data.n_traj": n_traj} if n_traj else None)


def controllers(problem: Problem, out: Path, *, deep_epochs: int, n_traj: int | None,
                val_seeds: int, weights, search_epochs: int, chosen: dict
                ) -> tuple[dict, list[Path]]:
    """CE-LQR, SOC-LQR (DMD, deep: w tuned), policy search (affine, MLP) and full information
    of ``problem``, every model and search made once under ``out``, and the files they were
    made from (for an evaluation's cache key); each tuning goes into
    ``chosen[(filter label, kind)]``."""
    files = lifted(problem, out, deep_epochs=deep_epochs, n_traj=n_traj)
    lifted_of = {kind: policies.load(files[kind], system=problem.system).model
                 for kind in ("dmd", "deep")}
    pols = {"ce_lqr": problem.policy("ce_lqr"),
            **problem.tuned_soc_lqr(lifted_of, n_seeds=val_seeds, grid=weights, chosen=chosen)}
    searched = {kind: problem.search(kind, out / f"search_{kind}",
                                     {"trainer.max_epochs": search_epochs}) for kind in SEARCHES}
    for kind, checkpoint in searched.items():
        pols[f"search_{kind}"] = policies.load(checkpoint, system=problem.system)
    pols["full_information"] = problem.policy("full_information")
    return pols, [files["dmd"], files["deep"], *searched.values()]


# the closed-form models of the read-out comparisons: {tag: (conf/model option, {read-out:
# controller name})}; the eDMD's fixed polynomial dictionary is the baseline a deep encoder must
# beat where [η; 1] is not enough
CLOSED_FORM = {
    "dmd": ("dmd", {"lqr": "soc_lqr_dmd"}),
    "bilinear_dmd": ("bilinear_dmd", {r: f"soc_bilinear_{r}" for r in READOUTS}),
    "edmd": ("edmd", {"lqr": "soc_lqr_edmd"}),
    "bilinear_edmd": ("bilinear_edmd", {"sdre": "soc_edmd_bilinear_sdre"}),
}
# the deep models: {tag: (model.bilinear, the read-out its training validates, {read-out: name})}
DEEP = {
    "deep": (False, "lqr", {"lqr": "soc_lqr_deep"}),
    "deep_bilinear": (True, "sdre", {r: f"soc_deep_bilinear_{r}" for r in DEEP_BILINEAR_READOUTS}),
}
MODELS = ("dmd", "bilinear_dmd", "deep", "deep_bilinear")  # what readout_models makes by default


@dataclass(frozen=True)
class DesignFailed:
    """A read-out whose design failed on its model (e.g. a lifted mode the input cannot reach):
    a controller that does not exist, reported as such rather than run."""

    model: Path
    reason: str


def models_of(names) -> list[str]:
    """The model tags (:data:`CLOSED_FORM`, :data:`DEEP`) whose controllers include one of
    ``names``."""
    return [tag for tag, (*_, named) in {**CLOSED_FORM, **DEEP}.items()
            if any(n in named.values() for n in names)]


def _fitted(problem: Problem, dataset: Path, kind: str, out: Path) -> Path:
    """Plain least squares; the well-posing ridge only where the data leave a direction
    unexcited (a Cholesky entry the filter keeps at zero): a ridge would blur the rows the CE
    dynamics hold exactly (b̂⁺ = b̂), which the read-outs split off as held coordinates."""
    try:
        return problem.fit(dataset, model=kind, out=out, settings={"overwrite": True})
    except ConfigError:
        return problem.fit(dataset, model=kind, out=out, settings={
            "overwrite": True, "model.ridge": models.WELL_POSED_RIDGE})


def _designed(problem: Problem, found: dict, model: Path, names: dict, out: Path) -> None:
    """Each read-out of ``names`` ({read-out: controller name}) of ``model``, its gain file
    ``out/<name>.gain.pt``, the finite horizon the evaluation's; a design that fails is kept
    as :class:`DesignFailed`."""
    for readout, name in names.items():
        try:
            gain = problem.design(model, readout=readout, out=out / f"{name}.gain.pt", settings={
                "design.finite_horizon.horizon": problem.horizon, "overwrite": True})
        except DesignError as exc:
            log.warning("%s: the %s design of %s failed (%s: %s); the controller is reported "
                        "as failed", name, readout, model, type(exc).__name__, exc)
            found[name] = DesignFailed(model, f"{type(exc).__name__}: {exc}")
            continue
        found[name] = (model, gain)


def _among(named: dict, names: Collection[str] | None) -> dict:
    return named if names is None else {r: n for r, n in named.items() if n in names}


def readout_models(problem: Problem, out: Path, *, deep_epochs: int, search_epochs: int,
                   kinds: Sequence[str] = MODELS, names: Collection[str] | None = None,
                   deep_callbacks: str = "default", trained: dict | None = None,
                   simulate: Mapping | None = None, train: Mapping | None = None,
                   search: Mapping | None = None) -> dict:
    """{controller name: (model file or checkpoint, its gain file)} of the problem's CE data:
    each model of ``kinds`` (:data:`CLOSED_FORM` fitted, under each of its read-outs; with
    ``deep_epochs`` the :data:`DEEP` ones trained for at most that many epochs with the
    callbacks option ``deep_callbacks``, their training's metrics into ``trained[tag]``; with
    ``names``, only the read-outs of those controllers designed; ``simulate``, ``train``,
    ``search``: more settings of those steps), and
    with ``search_epochs`` the policy searches (their gain None). A failed design is a
    :class:`DesignFailed`. Every step is the problem's cached one: a rerun reuses what is
    done."""
    unknown = [m for m in kinds if m not in CLOSED_FORM and m not in DEEP]
    if unknown:
        raise ConfigError(f"readout models: unknown {unknown}; choose from "
                          f"{[*CLOSED_FORM, *DEEP]}")
    dataset = problem.dataset(out / "ce.npz", simulate)
    found: dict = {}
    for tag in kinds:
        if tag in CLOSED_FORM:
            option, named = CLOSED_FORM[tag]
            _designed(problem, found, _fitted(problem, dataset, option, out / f"{tag}.pt"),
                      _among(named, names), out)
        elif deep_epochs:
            bilinear, validated, named = DEEP[tag]
            result = problem.train(dataset, out / tag, {
                "model.bilinear": bilinear, "trainer.max_epochs": deep_epochs,
                "design.readout": validated, **(train or {})}, groups={"callbacks": deep_callbacks})
            if trained is not None:
                trained[tag] = {**result["metrics"], "monitor": result.get("monitor", "")}
            _designed(problem, found, result["best"], _among(named, names), out)
    if search_epochs:
        for kind in SEARCHES:
            found[f"search_{kind}"] = (problem.search(
                kind, out / f"search_{kind}", {"trainer.max_epochs": search_epochs,
                                               **(search or {})}), None)
    return found
