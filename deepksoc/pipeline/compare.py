"""The controllers the comparison scripts put side by side on one system and filter, each of
their models, tunings and searches made once (the pipeline's cached steps), so that a killed
comparison picks up where it stopped (scripts/compare_systems.py, compare_controllers.py):

* CE-LQR and full information, from the plant;
* SOC-LQR with the DMD and the deep model of that filter's CE data (:mod:`.method`), each
  with its uncertainty weight w tuned on validation seeds (:func:`deepksoc.evaluation.tune_weight`);
* the direct policy search, affine and MLP (the ceiling), on the system's closed loop.
"""

from __future__ import annotations

import logging
from pathlib import Path

from deepksoc import config, costs, evaluation, policies, systems
from deepksoc.errors import ConfigError
from deepksoc.pipeline import compose, method, steps, training

log = logging.getLogger("deepksoc.pipeline")

SEARCHES = ("affine", "mlp")
# the longest stretch of a search's episode; longer evaluations are searched on 300-step
# episodes after 50 steps of burn-in (the paper's 1000-step average cost is stationary)
MAX_EPISODE, BURN_IN, WINDOW = 300, 50, 50
# The paper's own data recipe is the authors' single 10,000-step trajectory, which the deep
# model's windows cannot split into training and validation trajectories: its models here are
# fitted on data=many, as in the deep-vs-DMD comparison (docs/deep-koopman.md).
TRAINING_DATA = {"paper": "many"}


def arguments(ap) -> None:
    """The command-line options of the models, tunings and searches (the comparison scripts')."""
    ap.add_argument("--val-seeds", type=int, default=50, help="validation seeds of the w tuning (50)")
    ap.add_argument("--weights", type=float, nargs="+", default=list(evaluation.tuning.WEIGHTS),
                    help="the uncertainty weights w tried (0.25 0.5 1 2 4)")
    ap.add_argument("--deep-epochs", type=int, default=10, help="epochs of the deep model (10)")
    ap.add_argument("--search-epochs", type=int, default=20, help="epochs of each search (20)")
    ap.add_argument("--n-traj", type=int, default=None,
                    help="CE trajectories of the training data (default: the data config's)")


def option(group: str, system: str, fallback: str) -> str:
    """The system's own option of a config group (``conf/<group>/<system>.yaml``) if it has one."""
    return system if config.config_file(f"{group}/{system}.yaml") is not None else fallback


def evaluate_config(system: str, *overrides: str):
    """The evaluate config of ``system`` with its own ``eval`` and ``cost`` options where it has
    them (``cost=unknown_gain``: Q = diag(1, 0))."""
    return compose("evaluate", [f"system={system}", f"eval={option('eval', system, 'default')}",
                                f"cost={option('cost', system, 'paper')}", *overrides])


def lifted(system: str, filt: str, out: Path, *, deep_epochs: int, n_traj: int | None) -> dict:
    """The DMD model file (Ψ = [η; 1] with the ridge of 10⁻⁹ that the deep model's DMD start
    uses: in the light-dark data Σ stays diagonal, so one coordinate of η is identically zero)
    and the deep checkpoint of ``filt``'s CE data."""
    data = TRAINING_DATA.get(system) or option("data", system, "many")
    return method.lifted_models(
        system, filt, out, data=data, deep_epochs=deep_epochs,
        fit=[f"out={out / 'dmd.pt'}", "overwrite=true", "model.ridge=1e-9"],
        simulate=[f"data.n_traj={n_traj}"] if n_traj else [])


def searched(system: str, filt: str, kind: str, e, out: Path, epochs: int) -> Path:
    """best.ckpt of the ``kind`` policy search with ``filt``, on episodes as long as the
    evaluation's horizon (at most MAX_EPISODE steps, then BURN_IN steps of burn-in)."""
    horizon = int(e.horizon)
    episode = min(horizon, MAX_EPISODE)
    return training.search(compose("search", [
        f"system={system}", f"filter={filt}", f"search_policy={kind}", f"search.x0={e.x0.value}",
        f"search.episode={episode}", f"search.window={min(WINDOW, episode)}",
        f"search.burn_in={BURN_IN if horizon > MAX_EPISODE else 0}",
        f"search.val_horizon={horizon}", f"trainer.max_epochs={epochs}",
        "trainer.enable_progress_bar=false"]), out / f"search_{kind}", replace=True)["best"]


def controllers(name: str, filt, cfg, out: Path, *, deep_epochs: int, n_traj: int | None,
                val_seeds: int, weights, search_epochs: int, chosen: dict) -> dict:
    """CE-LQR, SOC-LQR (DMD, deep: w tuned), policy search (affine, MLP) and full information
    for the filter ``filt`` on system ``name`` under the evaluate config ``cfg``, every model
    and search made once under ``out``; each tuning goes into ``chosen[(filter label, kind)]``."""
    system = systems.build(cfg.system)
    cost, e = costs.build(cfg.cost), cfg.eval
    files = lifted(name, filt.name, out, deep_epochs=deep_epochs, n_traj=n_traj)
    yardsticks = policies.evaluation_policies(
        cfg.policy, ["ce_lqr", "full_information"], {}, system=system, filter=filt, cost=cost,
        allow_system_mismatch=False, redesign=False)
    models = {kind: policies.load(files[kind], system=system).model for kind in ("dmd", "deep")}
    pols = {"ce_lqr": yardsticks["ce_lqr"], **evaluation.tuned_soc_lqr(
        system, filt, models, cost, evaluation.run_settings(e), n_seeds=val_seeds,
        horizon=int(e.horizon), grid=weights, chosen=chosen)}
    for kind in SEARCHES:
        pols[f"search_{kind}"] = policies.load(
            searched(name, filt.name, kind, e, out, search_epochs), system=system)
    pols["full_information"] = yardsticks["full_information"]
    return pols


READOUTS = ("lqr", "sdre", "ilqr", "finite_horizon")


def _designed(found: dict, model: Path, tag: str, readouts, out: Path, cost: str,
              horizon: int) -> None:
    for readout in readouts:
        gain = out / f"{tag}-{readout}.gain.pt"
        steps.design_gain(compose("design", [
            f"model_path={model}", f"out={gain}", f"cost={cost}", f"design.readout={readout}",
            f"design.finite_horizon.horizon={horizon}", "overwrite=true"]))
        found[f"soc_{tag}_{readout}"] = (model, gain)


def _fitted(dataset: Path, kind: str, out: Path) -> Path:
    """Plain least squares; a ridge of 10⁻⁹ only where the data leave a direction unexcited (a
    Cholesky entry the filter keeps at zero): a ridge would blur the rows the CE dynamics hold
    exactly (b̂⁺ = b̂), which the read-outs split off as held coordinates."""
    try:
        return steps.fit(compose("fit", [f"data_path={dataset}", f"model={kind}", f"out={out}",
                                         "overwrite=true"]))[0]
    except ConfigError:
        return steps.fit(compose("fit", [f"data_path={dataset}", f"model={kind}", f"out={out}",
                                         "model.ridge=1e-9", "overwrite=true"]))[0]


def readout_models(name: str, filt: str, out: Path, horizon: int, cost: str, *, e,
                   deep_epochs: int, search_epochs: int, data: str | None = None,
                   extra: tuple[str, ...] = ()) -> dict[str, tuple[Path, Path | None]]:
    """{policy name: (model file or checkpoint, its gain file)} of the linear DMD (its LQR
    gain) and the bilinear DMD (every read-out) of ``filt``'s CE data (``data``: default the
    system's own data option, else ``many``), with ``deep_epochs`` the deep models (linear: LQR;
    bilinear: lqr, sdre, ilqr), with ``search_epochs`` the policy searches (their gain None);
    ``extra`` overrides (e.g. ``timing=current``) go to the simulate, train and search steps.
    Every step is the pipeline's cached one: a rerun reuses what is done."""
    data = data or option("data", name, "many")
    dataset, _ = steps.simulate(compose("simulate", [f"system={name}", f"data={data}",
                                                     f"filter={filt}", f"out={out / 'ce.npz'}",
                                                     *extra]))
    found = {}
    for kind, tag in (("dmd", "dmd"), ("bilinear_dmd", "bilinear")):
        model = _fitted(dataset, kind, out / f"{kind}.pt")
        _designed(found, model, tag, ("lqr",) if kind == "dmd" else READOUTS, out, cost, horizon)
    if deep_epochs:
        for bilinear, tag in ((False, "deep"), (True, "deep_bilinear")):
            best = training.train(compose("train", [
                f"system={name}", f"filter={filt}", f"train.data_path={dataset}", f"cost={cost}",
                f"model.bilinear={str(bilinear).lower()}", f"trainer.max_epochs={deep_epochs}",
                "trainer.enable_progress_bar=false", *extra]), out / tag, replace=True)["best"]
            _designed(found, best, tag, ("lqr", "sdre", "ilqr") if bilinear else ("lqr",), out,
                      cost, horizon)
    if search_epochs:
        for kind in SEARCHES:
            episode = min(horizon, MAX_EPISODE)
            checkpoint = training.search(compose("search", [
                f"system={name}", f"filter={filt}", f"cost={cost}", f"search_policy={kind}",
                f"search.x0={e.x0.value}", f"search.episode={episode}",
                f"search.window={min(WINDOW, episode)}",
                f"search.burn_in={BURN_IN if horizon > MAX_EPISODE else 0}",
                f"search.val_horizon={horizon}", f"trainer.max_epochs={search_epochs}",
                "trainer.enable_progress_bar=false", *extra]), out / f"search_{kind}",
                replace=True)["best"]
            found[f"search_{kind}"] = (checkpoint, None)
    return found


def cached_evaluation(path: Path, run) -> evaluation.Evaluation:
    """The evaluation saved at ``path``, or ``run()``'s, saved there (atomically)."""
    if Path(path).is_file():
        log.info("reusing the evaluation in %s", path)
        return evaluation.load_evaluation(path)
    ev = run()
    evaluation.save_evaluation(ev, path)
    return ev
