"""The method's controllers on one problem, each of their models, tunings and searches made once
through the problem's cached steps (:class:`~deepksoc.pipeline.problem.Problem`), so that a
killed comparison picks up where it stopped; the benchmark and the comparison scripts take them
from here:

* :func:`lifted` — the DMD model and the deep model of the problem's CE data;
* :func:`controllers` — CE-LQR, SOC-LQR of both (the uncertainty weight w tuned on validation
  seeds), the policy searches (affine, MLP) and full information;
* :func:`readout_models` — the linear and the bilinear DMD (and deep) models under every
  read-out, and the policy searches, as files.

One name per controller: ``soc_lqr_<model>`` for the LQR read-out of a model linear in u
(``dmd``, ``deep``), ``soc_<model>_<readout>`` for the read-outs of a bilinear one
(``bilinear``, ``deep_bilinear``), ``search_<class>`` for a searched policy.
"""

from __future__ import annotations

import logging
from pathlib import Path

from deepksoc import config, models, policies
from deepksoc.errors import ConfigError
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
    ``out/<name>.gain.pt``, the finite horizon the evaluation's."""
    for readout, name in names.items():
        gain = problem.design(model, readout=readout, out=out / f"{name}.gain.pt", settings={
            "design.finite_horizon.horizon": problem.horizon, "overwrite": True})
        found[name] = (model, gain)


def readout_models(problem: Problem, out: Path, *, deep_epochs: int, search_epochs: int
                   ) -> dict[str, tuple[Path, Path | None]]:
    """{controller name: (model file or checkpoint, its gain file)} of the linear DMD (its LQR
    gain) and the bilinear DMD (every read-out) of the problem's CE data; with ``deep_epochs``
    the deep models (linear: LQR; bilinear: lqr, sdre, ilqr); with ``search_epochs`` the policy
    searches (their gain None). Every step is the problem's cached one: a rerun reuses what is
    done."""
    dataset = problem.dataset(out / "ce.npz")
    found: dict = {}
    _designed(problem, found, _fitted(problem, dataset, "dmd", out / "dmd.pt"),
              {"lqr": "soc_lqr_dmd"}, out)
    _designed(problem, found, _fitted(problem, dataset, "bilinear_dmd", out / "bilinear_dmd.pt"),
              {r: f"soc_bilinear_{r}" for r in READOUTS}, out)
    if deep_epochs:
        for bilinear, tag in ((False, "deep"), (True, "deep_bilinear")):
            best = problem.train(dataset, out / tag, {"model.bilinear": bilinear,
                                                      "trainer.max_epochs": deep_epochs})["best"]
            names = ({r: f"soc_deep_bilinear_{r}" for r in DEEP_BILINEAR_READOUTS} if bilinear
                     else {"lqr": "soc_lqr_deep"})
            _designed(problem, found, best, names, out)
    if search_epochs:
        for kind in SEARCHES:
            found[f"search_{kind}"] = (problem.search(
                kind, out / f"search_{kind}", {"trainer.max_epochs": search_epochs}), None)
    return found
