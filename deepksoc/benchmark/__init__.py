"""The benchmarks a dual-control researcher runs (docs/benchmarks.md): one problem (a
``conf/benchmark/<name>.yaml``: its system, evaluation, cost, decision timing and the controllers
that apply to it), every controller on the same seeds with each Gaussian filter, one table.

A controller is either a policy config of the problem (``benchmark.policies``: ``ce_lqr`` →
``conf/policy/ce_lqr.yaml`` or, on the unknown-gain integrators, ``ce_gain``; ``dp``, ``mpc``,
``full_information``, the literature's laws, the value-of-information controllers ``adp``,
``adp_grid``, ``belief_ilqg``, ``dual_mpc`` of docs/dual-control.md; a fitted value is fitted
once into ``<out>/<filter>/<controller>/`` and loaded, a setting of ``benchmark.tuned`` chosen
on the validation seeds) or one of the method's (:data:`METHOD`: SOC-LQR of the DMD, the eDMD
and the deep model, w tuned on validation seeds; the bilinear DMD under each read-out, the
bilinear eDMD's and deep model's SDRE; the policy searches; the lookahead on an SOC design's
lifted value, ``benchmark.lookahead_design``'s: the DMD's by default, its ``benchmark.tuned``
setting chosen on the validation seeds), made by the pipeline's
cached steps under the problem's folder, each deep model trained until its monitored metric
stops improving (``benchmark.deep_callbacks``, ``benchmark.deep_epochs`` at most;
``training.csv``); a read-out whose design fails is a row that says so. The online planners
(:data:`PLANNERS`) run on the first ``mpc_seeds`` seeds. A controller that is neither is
refused by name. The problem is a :class:`~deepksoc.pipeline.problem.Problem` per filter, built
once from the file. Each (filter, controller) evaluation is saved on its own as it finishes
(``<out>/<filter>/<controller>.json``, with the key of everything it depends on:
:mod:`deepksoc.pipeline.cache`), so a killed run picks up at the next controller and a run with
other settings recomputes; the summary is rewritten from them at the end, merged into the
problem's earlier table (a run of a subset of the controllers replaces their rows and keeps the
others'):

* ``summary.csv``: :data:`COLUMNS`, one row per controller and filter; ``mean_realised`` and
  its 95% BCa interval over the seeds that did not diverge, ``diverged`` the fraction that did,
  ``recovered`` = (CE − controller)/(CE − full information) on mean realised cost, CE being
  ``ce_lqr`` and the three means taken over the controller's own seeds (the planners run on
  the first ``mpc_seeds`` of them, at most ``n_seeds``), ``online_compute`` the median seconds
  per step per trajectory, ``seconds`` the wall time of the controller's build (its tuning or
  fit, where it has one; the method's models, made once per filter, apart: ``training.csv``)
  and evaluation when it was computed (a reused evaluation keeps its first run's), ``draws``
  the version of the noise its seeds drew (:data:`deepksoc.streams.DRAWS`; a row kept from a
  table that has no such column used draws 1), ``settings`` the digest of what made the row,
  ``note`` why a row has no seeds (a failed design);
* ``training.csv``: :data:`TRAINING_COLUMNS`, one row per deep model and filter;
* ``summary.md``: the table at 3 significant digits, with the excess over the problem's floor
  where it has one, the notes, and the deep models' training;
* ``recovered.png``: the heat map of ``recovered`` (:func:`figure`), and
  ``outputs/benchmark/recovered.png`` of every problem with a summary.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from deepksoc import _faults, _lock, _workers, checks, config, evaluation, pipeline, policies, streams
from deepksoc._atomic import atomic_write
from deepksoc.errors import ConfigError
from deepksoc.pipeline import cache, compare, steps
from deepksoc.pipeline.problem import (
    Problem,
    cached_evaluation,
    evaluation_key,
    finished_evaluation,
    tuning_grid,
)

log = logging.getLogger("deepksoc.benchmark")

COLUMNS = ("controller", "filter", "n_seeds", "mean_realised", "median_realised", "ci_low",
           "ci_high", "diverged", "recovered", "online_compute", "seconds", "draws", "settings",
           "note")
# the deep models' training, one row per (model, filter): training.csv and summary.md
TRAINING_COLUMNS = ("model", "filter", "epochs", "best_epoch", "minutes", "monitor",
                    "val_realised_cost", "val_diverged", "val_multistep")
READOUTS = compare.READOUTS
METHOD = ("soc_lqr_dmd", "soc_lqr_edmd", "soc_lqr_deep",
          *(f"soc_bilinear_{r}" for r in READOUTS), "soc_edmd_bilinear_sdre",
          "soc_deep_bilinear_sdre", "search_affine", "search_mlp", "lookahead_lifted")
CE, FLOOR = "ce_lqr", "full_information"
PLANNERS = ("mpc", "dual_mpc", "belief_ilqg")  # online planners: on the first mpc_seeds seeds
LOOKAHEAD = "lookahead_lifted"  # the method's controller benchmark.tuned may tune
TEXT = ("controller", "filter", "settings", "note", "model", "monitor")  # not numbers
SETTINGS_DIGITS = 12  # of the evaluation's key (pipeline.cache): the row's settings, in short
ROOT = Path("outputs/benchmark")


def recovered(ce: float, controller: float, full_information: float) -> float:
    """(CE − controller)/(CE − full information): 0 at certainty equivalence, 1 at the
    full-information floor; NaN where CE is already at the floor (nothing to recover)."""
    gap = ce - full_information
    if not math.isfinite(gap) or gap <= 0 or not math.isfinite(controller):
        return float("nan")
    return (ce - controller) / gap


def chosen_controllers(spec) -> list[str]:
    """The controllers of ``benchmark.controllers`` (all of the problem's when empty), each
    checked to apply to the problem; CE and full information always run (``recovered``).
    With ``benchmark.deep_epochs=0`` no deep model is trained, and its controllers are none."""
    applies = [*spec.policies, *(m for m in METHOD if m not in spec.policies)]
    deep = {n for tag in compare.DEEP for n in compare.DEEP[tag][2].values()}
    if not spec.deep_epochs:
        applies = [n for n in applies if n not in deep]
    asked = list(spec.controllers) or applies
    for name in asked:
        if name in deep and not spec.deep_epochs:
            raise ConfigError(f"benchmark.controllers: {name!r} is a deep model's, and "
                              f"benchmark.deep_epochs=0 trains none; give it epochs or leave "
                              f"{name} out")
        if name not in applies:
            raise ConfigError(f"benchmark.controllers: {name!r} does not apply to the problem "
                              f"'{spec.name}'; its controllers: {', '.join(applies)}")
    for name in spec.tuned:  # a problem without one of them has nothing to tune
        if (name in METHOD and name != LOOKAHEAD) or name in (CE, FLOOR):
            raise ConfigError(f"benchmark.tuned: {name!r} is not tuned by benchmark.tuned (the "
                              f"method's controllers are tuned by their own settings, "
                              f"{CE} and {FLOOR} are references); it tunes the problems' "
                              f"policies (benchmark.policies) and {LOOKAHEAD}'s lookahead")
        tuning_grid(name, spec.tuned[name])  # refused before any evaluation
    if LOOKAHEAD in asked and config.config_file(f"policy/{spec.lookahead}.yaml") is None:
        raise ConfigError(f"benchmark.lookahead: no policy option {spec.lookahead!r} (the "
                          f"lookahead lookahead_lifted is built from); choose from "
                          f"{', '.join(o for o in config.group_options('policy') if 'lookahead' in o)}")
    designs = [m for m in METHOD if m.startswith("soc_")]
    if LOOKAHEAD in asked and spec.lookahead_design not in designs:
        raise ConfigError(f"benchmark.lookahead_design: {spec.lookahead_design!r} is no SOC "
                          f"design (the tail of lookahead_lifted is one's lifted value); choose "
                          f"from {', '.join(designs)}")
    if config.config_file(f"callbacks/{spec.deep_callbacks}.yaml") is None:
        raise ConfigError(f"benchmark.deep_callbacks: no callbacks option {spec.deep_callbacks!r}; "
                          f"choose from {', '.join(config.group_options('callbacks'))}")
    for needed in (CE, FLOOR):
        if needed not in spec.policies:
            raise ConfigError(f"benchmark.policies: the problem '{spec.name}' names no {needed!r} "
                              f"policy (recovered needs {CE} and {FLOOR})")
    return [*(n for n in (CE, FLOOR) if n not in asked), *asked]


def _tuned_soc_lqr(problem: Problem, name: str, model: Path, gain: Path, tuning: dict):
    """(SOC-LQR ``name`` of ``model`` at its w of ``tuning["weights"]``, that w): the w best on
    ``tuning["val_seeds"]`` validation seeds (:meth:`Problem.tuned_soc_lqr`)."""
    lifted = policies.load(model, gain, system=problem.system).model
    chosen = {}
    policy = problem.tuned_soc_lqr({name.removeprefix("soc_lqr_"): lifted},
                                   n_seeds=tuning["val_seeds"], grid=tuning["weights"],
                                   chosen=chosen)[name]
    (w, _), = chosen.values()
    return policy, w


def _method_controllers(problem: Problem, spec, names: list[str], out: Path,
                        trained: dict, settings: tuple) -> dict:
    """{name: (how to build it, what made it, the files it reads)} of the method's controllers
    among ``names`` (a :class:`~deepksoc.pipeline.compare.DesignFailed` where the design
    failed): their models made (or reused) under ``out``, each deep model trained until its
    monitored metric stops improving (``benchmark.deep_callbacks``, ``benchmark.deep_epochs``
    at most, the problem's ``benchmark.train`` settings; its metrics into ``trained``), the
    searches with its ``benchmark.search`` settings; SOC-LQR's w tuned on validation seeds when
    it is built; ``settings``: :func:`_method_settings`' for them."""
    needed, kinds, train, search = settings
    searches = any(n.startswith("search_") for n in names)
    made = compare.readout_models(
        problem, out, deep_epochs=spec.deep_epochs, kinds=kinds,
        names=needed, deep_callbacks=spec.deep_callbacks, trained=trained, train=train,
        search_epochs=spec.search_epochs if searches else 0, search=search)
    tuning = {"val_seeds": int(spec.val_seeds), "weights": list(spec.weights)}
    found = {}
    for name in names:
        if isinstance(made.get(name), compare.DesignFailed):
            found[name] = made[name]
        elif name.startswith("soc_lqr_"):
            model, gain = made[name]
            found[name] = (lambda n=name, m=model, g=gain: _tuned_soc_lqr(problem, n, m, g,
                                                                          tuning)[0],
                           tuning, (model, gain))
        elif name == LOOKAHEAD:  # the scenario tree on an SOC design's lifted value
            design = made[spec.lookahead_design]
            if isinstance(design, compare.DesignFailed):
                found[name] = design
                continue
            found[name] = _lookahead_controller(problem, spec, *design, tuning)
        else:
            model, gain = made[name]
            found[name] = (lambda m=model, g=gain: policies.load(m, g), {}, (model, gain))
    return found


def _method_settings(problem: Problem, spec, names: list[str], out: Path) -> tuple:
    """(the controllers the method builds, their models' kinds, the deep trainings' and the
    searches' settings) for ``names`` — each step's config composed, so that a setting the step
    lacks is refused by name (:class:`~deepksoc.errors.ConfigError`)."""
    needed = [*names, *([spec.lookahead_design] if LOOKAHEAD in names else [])]
    kinds, train = compare.models_of(needed), config.dotted(spec.train)
    search = config.dotted(spec.search)
    if isinstance(search.get("search.base"), str):  # its node as this problem composes it
        search["search.base"] = config.container(problem.policy_node(search["search.base"]))
    if any(k in compare.DEEP for k in kinds):
        problem.train_config(out / "ce.npz", train, groups={"callbacks": spec.deep_callbacks})
    if any(n.startswith("search_") for n in names):
        problem.config("search", search)
    return needed, kinds, train, search


def _lookahead_controller(problem: Problem, spec, model: Path, gain: Path, tuning: dict) -> tuple:
    """(how to build it, what made it, the files it reads) of :data:`LOOKAHEAD`: the
    ``benchmark.lookahead`` option on the lifted value of ``benchmark.lookahead_design``'s
    model and gain, at that row's tuned w where it is an SOC-LQR row, with the setting of
    ``benchmark.tuned.lookahead_lifted`` (where the problem has it) chosen on the validation
    seeds: the quadrature's nodes, 1 being the branch at the predicted measurement alone (a
    lifted quadratic value prices the spread of the next mean as a cost: docs/benchmarks.md)."""
    value = {"_target_": "deepksoc.policies.lookahead.LiftedValue", "model": str(model),
             "gain": str(gain)}
    node = config.container(problem.policy_node(spec.lookahead, {"value": value}))
    grid = config.container(spec.tuned[LOOKAHEAD]) if LOOKAHEAD in spec.tuned else None
    seeds = int(spec.val_seeds)
    weighted = spec.lookahead_design.startswith("soc_lqr_")  # its row's w: tuned on validation

    def build():
        tail = value
        if weighted:
            _, w = _tuned_soc_lqr(problem, spec.lookahead_design, model, gain, tuning)
            log.info("%s: the value of %s at w = %g (its row's, tuned on validation)", LOOKAHEAD,
                     spec.lookahead_design, w)
            tail = {**value, "uncertainty_weight": w}
        if grid is None:
            return problem.policy(spec.lookahead, LOOKAHEAD, {"value": tail})
        return problem.tuned_policy(spec.lookahead, grid, n_seeds=seeds, name=LOOKAHEAD,
                                    settings={"value": tail})

    made = {"lookahead": node, **({"tuning": tuning} if weighted else {}),
            **({"tuned": grid, "val_seeds": seeds} if grid is not None else {})}
    return build, (made if weighted or grid is not None else node), (model, gain)


def _policy_controller(problem: Problem, spec, name: str, folder: Path) -> tuple:
    """(how to build it, what made it, the files it reads) of the problem's own controller
    ``name``: its policy built; an ``adp`` node fitted once in ``folder/<name>`` and loaded;
    one of ``benchmark.tuned`` with its setting tuned on the validation seeds."""
    option = spec.policies[name]
    made = config.container(problem.policy_node(option))
    if name in spec.tuned:
        grid = config.container(spec.tuned[name])
        seeds = int(spec.val_seeds)
        return (lambda: problem.tuned_policy(option, grid, n_seeds=seeds, name=name),
                {"node": made, "tuned": grid, "val_seeds": seeds}, ())
    if problem.fits(option):
        return lambda: problem.fitted_policy(option, folder / name, name), made, ()
    return lambda: problem.policy(option, name), made, ()


def resolve_workers(value, *, sweep: bool = False) -> int:
    """The processes a run takes at a time for the setting ``workers`` (a count, or "auto": the
    cores this process may use at its torch thread count; 1 in a ``-m`` sweep, whose launcher
    runs the problems side by side)."""
    if value == "auto":
        if sweep:
            return 1
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        return max(1, (cores or 1) // torch.get_num_threads())
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"workers: a count of processes (1 or more) or 'auto', got {value!r}")
    return value


def run(spec, out: Path | None = None, *, workers: int = 1) -> list[dict]:
    """Every chosen controller of the problem ``spec`` (a ``benchmark`` node) with each of its
    filters, evaluated (or reused: :mod:`deepksoc.pipeline.cache`), then the summary written;
    returns its rows. ``workers`` > 1 runs its jobs (:func:`jobs`) side by side, each in a
    process of its own on this process's thread count, ``workers`` at a time
    (:mod:`deepksoc._workers`): the same rows, the work on as many cores."""
    out = Path(out or ROOT / spec.name)
    with _lock.held(out, "benchmark"):
        names = chosen_controllers(spec)
        sizes = {"n_seeds": checks.positive_int("benchmark.n_seeds", spec.n_seeds),
                 "mpc_seeds": checks.positive_int("benchmark.mpc_seeds", spec.mpc_seeds)}
        workers = checks.positive_int("workers", workers)
        if sizes["mpc_seeds"] > sizes["n_seeds"]:  # the planners' seeds are the first of the others'
            log.info("benchmark.mpc_seeds=%d is more than benchmark.n_seeds=%d: the planners run on "
                     "the %d seeds", sizes["mpc_seeds"], sizes["n_seeds"], sizes["n_seeds"])
            sizes["mpc_seeds"] = sizes["n_seeds"]
        problems = {f: Problem.from_spec(spec, filter=f) for f in spec.filters}
        own = [n for n in names if n not in spec.policies]
        # every filter's trainings and searches composed before the first evaluation
        settings = {f: _method_settings(problem, spec, own, out / f)
                    for f, problem in problems.items()} if own else {}
        # a policy's evaluation found finished is read here: a process per reused row would
        # cost its start alone (a rerun with everything cached: 36 s on two cores against 6)
        reused = {} if workers == 1 else {
            (f, n): ev for f, problem in problems.items() for n in names if n in spec.policies
            and (ev := _finished(problem, spec, n, sizes, out / f)) is not None}
        planned = jobs(spec, problems, names, out, skip=reused) if workers > 1 else []
        parts = [(f, ({k: ev for k, ev in reused.items() if k[0] == f}, {}, None))
                 for f in problems]
        if len(planned) > 1:
            node = config.container(spec)
            log.info("benchmark %s: %d jobs, %d processes at a time: %s", spec.name,
                     len(planned), workers, ", ".join(label for label, _, _ in planned))
            done = _workers.run(
                {label: (_filter_job, (node, f, group, sizes, out, torch.get_num_threads(),
                                       pipeline.composition_folder()))
                 for label, f, group in planned}, workers, what=f"benchmark {spec.name}")
            parts += [(f, done[label]) for label, f, _ in planned]
        else:  # one process: this one
            parts += [(f, filter_rows(problem, f, spec, [n for n in names if (f, n) not in reused],
                                      sizes, settings.get(f), out / f, progress=steps.on_terminal()))
                      for f, problem in problems.items()]
        made, failed, trained = {}, {}, {}
        for f, (evaluated, failures, models) in parts:
            made.update(evaluated)
            failed.update(failures)
            if models is not None:
                trained[f] = models
        # the filters' and controllers' order, whichever job finished first
        evaluations = {(f, n): made[f, n] for f in problems for n in names if (f, n) in made}
        trained = {f: trained[f] for f in problems if f in trained}
        rows = merged(read_rows(out / "summary.csv"),
                      [*summary_rows(evaluations), *failed_rows(failed)], names)
        write(spec, rows, out, merged_training(read_training(out / "training.csv"),
                                               training_rows(trained)))
        return rows


def jobs(spec, problems: dict[str, Problem], names: list[str], out: Path,
         skip=frozenset()) -> list[tuple[str, str, list[str]]]:
    """(label, filter, controllers) of each job of a run on several processes, in the order
    they start. Per filter: the method's controllers in one job (they share its data, its
    models and their trainings), each policy that is tuned, fitted, plans online or solves a
    belief DP in a job of its own, and the other policies (closed-form laws: seconds each) in
    one. The jobs the last run in ``out`` did not time first, by kind in that order, then the
    others slowest first by its recorded seconds (``summary.csv``, the method's with its
    trainings' minutes): longest first, as :func:`slowest_first` orders a sweep's problems.
    ``skip``: the (filter, policy) pairs left out (their evaluations reused in the parent)."""
    own = [n for n in names if n not in spec.policies]
    planned = []
    for f, problem in problems.items():
        if own:
            planned.append((0, f, "method", own))
        rest = []
        for name in names:
            if name in own or (f, name) in skip:
                continue
            rank = _job_rank(problem, spec, name)
            if rank is None:
                rest.append(name)
            else:
                planned.append((rank, f, name, [name]))
        if rest:
            planned.append((len(_JOB_KINDS) + 1, f, "others", rest))
    recorded = {(r["filter"], r["controller"]): r["seconds"] for r in read_rows(out / "summary.csv")}
    training = {}
    for t in read_training(out / "training.csv"):
        training[t["filter"]] = training.get(t["filter"], 0.0) + 60 * t["minutes"]

    def seconds(job) -> float | None:
        _, f, label, group = job
        times = [recorded.get((f, n), math.nan) for n in group]
        if not all(math.isfinite(t) for t in times):
            return None
        return sum(times) + (training.get(f, 0.0) if label == "method" else 0.0)

    timed = [(job, seconds(job)) for job in planned]
    order = (sorted((job for job, t in timed if t is None), key=lambda job: job[0])
             + [job for job, t in sorted(((j, t) for j, t in timed if t is not None),
                                         key=lambda jt: -jt[1])])
    return [(f"{f} {label}", f, group) for _, f, label, group in order]


_JOB_KINDS = ("tuned", "fitted", "planner", "dp")  # a policy with a job of its own, by rank


def _finished(problem: Problem, spec, name: str, sizes: dict, folder: Path):
    """The policy ``name``'s evaluation in ``folder`` where it is finished under the key this
    run gives it (read without building the policy), else None."""
    if not (folder / f"{name}.json").is_file():
        return None
    _, made, files = _policy_controller(problem, spec, name, folder)
    return finished_evaluation(folder / f"{name}.json", _row_key(problem, name, made, files, sizes))


def _seeds(name: str, sizes: dict) -> int:
    """The seeds the controller ``name`` runs on: the planners' first ``mpc_seeds``."""
    return sizes["mpc_seeds" if name in PLANNERS else "n_seeds"]


def _row_key(problem: Problem, name: str, made, files, sizes: dict) -> str:
    """The key of the controller ``name``'s evaluation (:func:`evaluation_key`) in this run."""
    return evaluation_key(problem, name, made, n_seeds=_seeds(name, sizes),
                          horizon=problem.horizon, files=files)


def _job_rank(problem: Problem, spec, name: str) -> int | None:
    """The kind's rank (1-based in :data:`_JOB_KINDS`) of a policy that runs in a job of its
    own (:func:`jobs`), None for one that runs with the other closed-form policies."""
    option = spec.policies[name]
    if name in spec.tuned:
        return 1
    if problem.fits(option):
        return 2
    if name in PLANNERS:
        return 3
    if str(problem.policy_node(option).get("_target_", "")).startswith("deepksoc.policies.belief_dp."):
        return 4
    return None


def filter_rows(problem: Problem, filt_name: str, spec, names: list[str], sizes: dict,
                settings: tuple | None, folder: Path, *,
                progress: bool = False) -> tuple[dict, dict, dict | None]:
    """The filter ``filt_name``'s part of :func:`run`: ({(filter, controller): evaluation},
    {(filter, controller): why its design failed}, the deep models' training metrics or None
    where the method's models were not made), each controller evaluated (or reused) under
    ``folder``."""
    evaluations, failed, trained = {}, {}, None
    method: dict | None = None
    for name in names:
        n_seeds = _seeds(name, sizes)
        if name in spec.policies:
            build, made, files = _policy_controller(problem, spec, name, folder)
        else:
            if method is None:  # the method's models, made once per filter
                trained = {}
                method = _method_controllers(problem, spec, [n for n in names
                                                             if n not in spec.policies],
                                             folder, trained, settings)
            if isinstance(method[name], compare.DesignFailed):
                failed[filt_name, name] = method[name].reason
                continue
            build, made, files = method[name]

        def evaluated(build=build, name=name, n_seeds=n_seeds):
            log.info("benchmark %s: %s with the %s on %d seeds", spec.name, name,
                     problem.filter.describe(), n_seeds)
            return problem.evaluate({name: build()}, n_seeds=n_seeds, progress=progress)

        evaluations[filt_name, name] = cached_evaluation(
            folder / f"{name}.json", _row_key(problem, name, made, files, sizes), evaluated)
        _faults.checkpoint(f"benchmark.{filt_name}.{name}")
    return evaluations, failed, trained


def _filter_job(node: dict, filt: str, names: list[str], sizes: dict, out: Path, threads: int,
                compositions: Path | None) -> tuple[dict, dict, dict | None]:
    """:func:`filter_rows` in a worker process: the problem and its method's settings made
    again from the spec's resolved ``node``, on ``threads`` threads, compositions kept where
    the parent keeps them."""
    torch.set_num_threads(threads)
    pipeline.keep_compositions(compositions)
    spec = OmegaConf.create(node)
    problem = Problem.from_spec(spec, filter=filt)
    own = [n for n in names if n not in spec.policies]
    settings = _method_settings(problem, spec, own, out / filt) if own else None
    return filter_rows(problem, filt, spec, names, sizes, settings, out / filt)


def summary_rows(evaluations: dict) -> list[dict]:
    """One row of :data:`COLUMNS` per (filter, controller) evaluation. ``recovered`` is paired:
    CE's and full information's means are taken over the controller's own seeds (by seed)."""
    rows = []
    for (filt, name), ev in evaluations.items():
        cost = ev.column(name, "realised_cost")
        n = len(cost)
        mean, low, high = evaluation.bca_mean(cost)
        finite = cost[np.isfinite(cost)]
        rows.append({
            "controller": name, "filter": filt, "n_seeds": n, "mean_realised": mean,
            "median_realised": _finite_median(cost), "ci_low": low, "ci_high": high,
            "diverged": float(1 - finite.size / n),
            "recovered": _paired_recovered(evaluations, filt, name),
            "online_compute": _finite_median(ev.column(name, "online_compute")),
            "seconds": float(ev.meta.get("seconds", float("nan"))),
            "draws": streams.draws_of(ev.meta),
            "settings": (cache.recorded(ev.meta) or "")[:SETTINGS_DIGITS], "note": ""})
    return rows


def failed_rows(failed: dict) -> list[dict]:
    """A row per (filter, controller) whose design failed: no seed run, the reason its note."""
    nan = float("nan")
    return [{"controller": name, "filter": filt, "n_seeds": 0,
             **dict.fromkeys(("mean_realised", "median_realised", "ci_low", "ci_high",
                              "diverged", "recovered", "online_compute", "seconds"), nan),
             "draws": streams.DRAWS, "settings": "", "note": f"design failed: {reason}"}
            for (filt, name), reason in failed.items()]


def training_rows(trained: dict) -> list[dict]:
    """A row of :data:`TRAINING_COLUMNS` per deep model trained (or reused) in this run
    (``trained``: {filter: {model tag: its training's metrics}})."""
    nan = float("nan")
    return [{"model": tag, "filter": filt, "epochs": int(m["epochs"]),
             "best_epoch": m.get("best_epoch", nan), "minutes": m["train_seconds"] / 60,
             "monitor": m["monitor"], "val_realised_cost": m.get("val_realised_cost", nan),
             "val_diverged": m.get("val_diverged", nan), "val_multistep": m["val_multistep"]}
            for filt, models in trained.items() for tag, m in models.items()]


def merged_training(kept: list[dict], made: list[dict]) -> list[dict]:
    """The training table after a run: its rows, and an earlier run's for the (model, filter)
    it did not train."""
    fresh = {(r["model"], r["filter"]) for r in made}
    return [*made, *(r for r in kept if (r["model"], r["filter"]) not in fresh)]


def _paired_recovered(evaluations: dict, filt: str, name: str) -> float:
    """``recovered`` of ``name`` with the three means over the seeds it ran (a planner's are the
    first of the others'); seeds CE or full information did not run are left out, said."""
    def by_seed(controller):
        ev = evaluations[filt, controller]
        return dict(zip(ev.column(controller, "seed").astype(int),
                        ev.column(controller, "realised_cost"), strict=True))

    own, ce, floor = by_seed(name), by_seed(CE), by_seed(FLOOR)
    seeds = [s for s in own if s in ce and s in floor]
    if len(seeds) < len(own):
        log.warning("benchmark: %s (%s) ran %d seeds that %s or %s did not; its recovered is "
                    "over the %d they share", name, filt, len(own) - len(seeds), CE, FLOOR,
                    len(seeds))
    if not seeds:
        return float("nan")
    mean = {c: _finite_mean(np.array([d[s] for s in seeds])) for c, d in
            (("own", own), ("ce", ce), ("floor", floor))}
    return recovered(mean["ce"], mean["own"], mean["floor"])


def _finite_mean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.mean(finite)) if finite.size else float("nan")


def merged(kept: list[dict], made: list[dict], names: list[str]) -> list[dict]:
    """The problem's table after a run: the rows it made, and the rows of an earlier run
    (``kept``) for every (controller, filter) it did not touch, each with its ``settings``
    digest; ordered by filter, then the problem's controllers, then the earlier rows'."""
    fresh = {(r["controller"], r["filter"]) for r in made}
    rows = [*made, *(r for r in kept if (r["controller"], r["filter"]) not in fresh)]
    filters = list(dict.fromkeys(r["filter"] for r in rows))
    order = list(dict.fromkeys([*names, *(r["controller"] for r in rows)]))
    return sorted(rows, key=lambda r: (filters.index(r["filter"]), order.index(r["controller"])))


def _finite_median(values: np.ndarray) -> float:
    """The median over the finite entries; NaN where there are none (every seed diverged)."""
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else float("nan")


def markdown(spec, rows: list[dict], training: list[dict] = ()) -> str:
    """The summary as a markdown table, numbers at 3 significant digits (with the excess over
    the problem's floor, if any), each row's note below it, then the deep models' training."""
    floor = spec.floor
    head = [c for c in COLUMNS if c != "note"] + (["excess over floor"] if floor is not None
                                                  else [])
    out = [f"**{spec.name}** ({spec.description}; {spec.timing} timing)", "",
           "| " + " | ".join(head) + " |", "|---|---|" + "---:|" * (len(head) - 2)]
    for r in rows:
        cells = [r["controller"], r["filter"], str(r["n_seeds"])]
        cells += [_cell(r[k], ".3g") for k in ("mean_realised", "median_realised", "ci_low",
                                                "ci_high")]
        cells += [_cell(r["diverged"], ".3f"), _cell(r["recovered"], ".3g"),
                  _cell(r["online_compute"], ".2e"), _cell(r["seconds"], ".3g"),
                  str(r["draws"]), r["settings"] or "–"]
        if floor is not None:
            cells.append(_cell(r["mean_realised"] - floor, ".3g"))
        out.append("| " + " | ".join(cells) + " |")
    out += ["", "draws: the version of the noise the row's seeds drew (deepksoc.streams); "
            "settings: the digest of what made the row's evaluation (its policy's settings, "
            "the problem, the seed count, the files it read)."]
    if any(r["diverged"] == 1.0 for r in rows):
        out += ["", "–: every seed diverged (no cost to average)."]
    notes = [f"* {r['controller']} ({r['filter']}): {r['note']}" for r in rows if r["note"]]
    if notes:
        out += ["", *notes]
    if training:
        out += ["", "The deep models' training (until the monitored metric stopped improving: "
                f"benchmark.deep_callbacks={spec.deep_callbacks}, at most "
                f"benchmark.deep_epochs={spec.deep_epochs} epochs; the metrics are the chosen "
                "checkpoint's):", "",
                "| model | filter | epochs | best epoch | minutes | monitor | val_realised_cost "
                "| val_diverged | val_multistep |", "|---|---|---:|---:|---:|---|---:|---:|---:|"]
        for t in training:
            out.append(f"| {t['model']} | {t['filter']} | {int(t['epochs'])} | "
                       f"{_cell(t['best_epoch'], '.0f')} | {t['minutes']:.2f} | {t['monitor']} | "
                       f"{_cell(t['val_realised_cost'], '.4g')} | "
                       f"{_cell(t['val_diverged'], '.2f')} | {_cell(t['val_multistep'], '.4g')} |")
    return "\n".join(out)


def _cell(value: float, spec: str) -> str:
    return format(value, spec) if math.isfinite(value) else "–"


def write(spec, rows: list[dict], out: Path, training: list[dict] = ()) -> dict[str, Path]:
    """summary.csv, training.csv (where deep models were trained), summary.md and
    recovered.png of one problem (each written atomically), then the figure of every problem
    under ``out``'s parent."""
    out.mkdir(parents=True, exist_ok=True)

    def table(columns, table_rows):
        def to(fh):
            w = csv.DictWriter(fh, fieldnames=columns, lineterminator="\n")
            w.writeheader()
            w.writerows(table_rows)
        return to

    paths = {"csv": out / "summary.csv", "markdown": out / "summary.md",
             "plot": out / "recovered.png"}
    atomic_write(paths["csv"], table(COLUMNS, rows), "w")
    if training:
        paths["training"] = out / "training.csv"
        atomic_write(paths["training"], table(TRAINING_COLUMNS, training), "w")
    atomic_write(paths["markdown"],
                 lambda fh: fh.write(markdown(spec, rows, training) + "\n"), "w")
    figure({spec.name: rows}, paths["plot"])
    paths["figure"] = figure(read_summaries(out.parent), out.parent / "recovered.png")
    return paths


def read_rows(path: Path) -> list[dict]:
    """The rows of one ``summary.csv`` (none where there is no file); a file of an older
    deepksoc, without the ``settings``, ``note``, ``seconds`` or ``draws`` column, reads with
    them empty (NaN seconds) and draws 1, the noise such files were made with."""
    return _read(path, {"settings": "", "note": "", "seconds": float("nan"), "draws": 1},
                 ("n_seeds", "draws"))


def read_training(path: Path) -> list[dict]:
    """The rows of one ``training.csv`` (none where there is no file)."""
    return _read(path, {}, ("epochs",))


def _read(path: Path, defaults: dict, counts) -> list[dict]:
    path = Path(path)
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return [{k: v if k in TEXT else int(v) if k in counts else float(v)
                 for k, v in {**defaults, **r}.items()} for r in csv.DictReader(fh)]


def recorded_seconds(folder: Path) -> float | None:
    """What a problem's table took to compute from nothing, by its files in ``folder``: its
    rows' ``seconds`` (each controller's build and evaluation; a reused row keeps its first
    run's) and its deep models' training; None where no row recorded a time."""
    seconds = [r["seconds"] for r in read_rows(Path(folder) / "summary.csv")
               if math.isfinite(r["seconds"])]
    if not seconds:
        return None
    return sum(seconds) + 60 * sum(t["minutes"] for t in read_training(Path(folder) / "training.csv"))


def slowest_first(names, root: Path = ROOT) -> list[tuple[str, float | None]]:
    """The problems in the order a parallel sweep should start them, each with its recorded
    seconds: those never timed first (as given: their time is unknown), then the slowest
    first. Longest-first keeps a long problem from starting last while the other workers
    idle (Graham's LPT bound: within 4/3 of the best makespan)."""
    timed = [(name, recorded_seconds(Path(root) / name)) for name in names]
    return ([t for t in timed if t[1] is None]
            + sorted((t for t in timed if t[1] is not None), key=lambda t: -t[1]))


def sweep_slowest_first(argv: list[str], root: Path = ROOT) -> tuple[list[str], str]:
    """A multirun's command line with its ``benchmark=a,b,…`` sweep reordered by
    :func:`slowest_first`, and a line saying the order (empty where nothing was reordered: no
    ``-m``, a single problem, an ``out_dir`` of the user's, or a sweep that is not a plain
    list)."""
    if not {"-m", "--multirun"} & set(argv) or any(a.startswith("out_dir=") for a in argv):
        return argv, ""
    at = [i for i, a in enumerate(argv) if a.startswith("benchmark=")]
    if len(at) != 1:
        return argv, ""
    values = argv[at[0]].partition("=")[2]
    if any(c in values for c in "()[]{}*") or "," not in values:
        return argv, ""
    order = slowest_first(values.split(","), root)
    said = ", ".join(f"{n} ({'not timed' if t is None else f'{t / 60:.0f} min'})" for n, t in order)
    out = list(argv)
    out[at[0]] = "benchmark=" + ",".join(n for n, _ in order)
    return out, f"the problems started slowest first, by their last recorded times: {said}"


def read_summaries(root: Path) -> dict[str, list[dict]]:
    """{problem: rows} of every ``<root>/<problem>/summary.csv``."""
    return {path.parent.name: read_rows(path) for path in sorted(Path(root).glob("*/summary.csv"))}


def figure(summaries: dict[str, list[dict]], path: Path) -> Path:
    """One heat map of every problem and filter (rows) × controller (columns): the colour is
    ``recovered`` clipped to [−1, 1] (CE 0, full information 1, both left out as columns), the
    cell reads it at 3 significant digits over the row's seed count; a cell whose controller
    diverged on some seeds is framed and says on how many; a blank cell was not run.

    Drawn only where the rows differ from those the figure at ``path`` was drawn from (their
    digest kept beside it, ``.<name>.drawn``, written after the figure): a rerun with every
    evaluation reused, or the next job of a sweep over other problems, draws nothing new."""
    path = Path(path)
    drawn = cache.key("figure", summaries)  # the rows and the code that draws them
    stamp = path.with_name(f".{path.name}.drawn")
    if path.is_file() and stamp.is_file() and stamp.read_text() == drawn:
        return path
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = [(p, f) for p, rows in summaries.items()
             for f in dict.fromkeys(r["filter"] for r in rows)]
    names = list(dict.fromkeys(r["controller"] for rows in summaries.values() for r in rows
                               if r["controller"] not in (CE, FLOOR)))
    cells = {(p, r["filter"], r["controller"]): r for p, rows in summaries.items() for r in rows}
    value = np.full((len(lines), len(names)), np.nan)
    for i, (p, f) in enumerate(lines):
        for j, c in enumerate(names):
            if (p, f, c) in cells:
                value[i, j] = cells[p, f, c]["recovered"]
    fig, ax = plt.subplots(figsize=(2.0 + 0.95 * max(1, len(names)),
                                    1.6 + 0.42 * max(1, len(lines))))
    image = ax.imshow(np.clip(value, -1, 1), cmap="RdBu", vmin=-1, vmax=1, aspect="auto")
    ax.set_facecolor("0.92")  # not run
    for i, (p, f) in enumerate(lines):
        for j, c in enumerate(names):
            row = cells.get((p, f, c))
            if row is None:
                continue
            v = row["recovered"]
            text = (f"{_short(v)}\n{int(row['n_seeds'])} seeds" if row["n_seeds"]
                    else "design\nfailed")
            if row["diverged"] > 0:
                text += f"\n✕ {row['diverged']:.0%}"
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="k", lw=1.5))
            dark = math.isfinite(v) and abs(v) > 0.6
            ax.text(j, i, text, ha="center", va="center", fontsize=6,
                    color="w" if dark else "k")
    ax.set_xticks(range(len(names)), names, rotation=35, ha="right", fontsize=7)
    ax.set_yticks(range(len(lines)), [f"{p} · {f}" for p, f in lines], fontsize=7)
    ax.set_title("recovered = (CE − controller)/(CE − full information), paired over each "
                 "cell's seeds\n0: certainty equivalence, 1: full information; ✕ and a frame: "
                 "diverged on that share of seeds; blank: not run; –: undefined", fontsize=7)
    fig.colorbar(image, ax=ax, fraction=0.03, pad=0.01, label="recovered (clipped to ±1)")
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110), "wb")
    plt.close(fig)
    atomic_write(stamp, lambda fh: fh.write(drawn), "w")
    return path


def _short(value: float) -> str:
    """A cell's number at 3 significant digits, never wider than a cell (−7.1e+08)."""
    if not math.isfinite(value):
        return "–"
    return f"{value:.3g}" if abs(value) < 1e3 else f"{value:.2g}"
