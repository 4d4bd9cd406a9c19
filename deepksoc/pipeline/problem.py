"""A control problem as one value, handed to every step.

A :class:`Problem` is what a ``conf/benchmark/<name>.yaml`` describes: the plant, the filter with
its decision timing, the cost, the evaluation's settings and the recipe of the method's
certainty-equivalence data, each the object its config group builds. It is built once
(:meth:`Problem.named` from a problem's file, :meth:`Problem.of` from group options), and the
steps take it: :meth:`~Problem.dataset` (simulate), :meth:`~Problem.fit`, :meth:`~Problem.design`,
:meth:`~Problem.train`, :meth:`~Problem.search`, :meth:`~Problem.policy` (a ``conf/policy``
controller built for it) and :meth:`~Problem.evaluate` (the closed loops, cached by
:mod:`.cache` when given a file). The demo, the benchmark, the comparison scripts and the
tests' artefacts chain the steps through it; :meth:`Problem.config` is the one place a problem
becomes a step's config, from its group options and a mapping of the step's own settings.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from deepksoc import _lock, config, costs, evaluation, filters, models, policies, systems
from deepksoc.costs import Cost
from deepksoc.errors import ConfigError
from deepksoc.filters import BeliefFilter
from deepksoc.pipeline import cache, compose, runs, steps
from deepksoc.policies import adp
from deepksoc.systems.base import System

log = logging.getLogger("deepksoc.pipeline")

# the config groups a problem chooses an option of (a step's config takes those it has)
GROUPS = ("system", "filter", "timing", "cost", "eval", "data")
# where a system has no option of its own in these groups, the problem takes this one
FALLBACK = {"cost": "paper", "eval": "default", "data": "many"}


@functools.cache
def _groups_of(step: str) -> frozenset[str]:
    """The config groups ``conf/<step>.yaml``'s defaults list chooses."""
    return frozenset(compose(step, [], with_hydra=True).hydra.runtime.choices)


def own_option(group: str, system: str) -> str:
    """The system's own option of ``group`` (``conf/<group>/<system>.yaml``), else the fallback."""
    return system if config.config_file(f"{group}/{system}.yaml") is not None else FALLBACK[group]


@dataclass(frozen=True)
class Problem:
    """A control problem (module docstring). ``options``: the option of each group of
    :data:`GROUPS` it was built from (what its configs are composed with); ``eval``: the
    composed ``eval`` node (seeds, horizon, x0, ...); ``data``: the composed ``data`` node (the
    recipe of the method's CE data)."""

    options: Mapping[str, str]
    system: System
    filter: BeliefFilter
    cost: Cost
    eval: DictConfig = field(repr=False)
    data: DictConfig = field(repr=False)
    name: str = ""
    description: str = ""

    @classmethod
    def of(cls, system: str, *, filter: str = "ekf", timing: str = "predicted",
           cost: str | None = None, eval: str | None = None, data: str | None = None,
           name: str | None = None, description: str = "") -> Problem:
        """The problem of these group options; ``cost``, ``eval``, ``data`` default to the
        system's own option where it has one (``conf/cost/unknown_gain.yaml``), else
        :data:`FALLBACK`'s."""
        options = {"system": system, "filter": filter, "timing": timing,
                   "cost": cost or own_option("cost", system),
                   "eval": eval or own_option("eval", system),
                   "data": data or own_option("data", system)}
        evaluate = compose("evaluate", _choices(options, "evaluate"))
        built = systems.build(evaluate.system)
        return cls(options=options, system=built, filter=filters.build(evaluate.filter, built),
                   cost=costs.build(evaluate.cost), eval=evaluate.eval,
                   data=compose("simulate", _choices(options, "simulate")).data,
                   name=name or system, description=description)

    @classmethod
    def named(cls, name: str, *, filter: str = "ekf") -> Problem:
        """The problem of ``conf/benchmark/<name>.yaml`` with ``filter``."""
        return cls.from_spec(cls.spec_of(name), filter=filter)

    @staticmethod
    def spec_of(name: str) -> DictConfig:
        """The composed ``benchmark`` node of ``conf/benchmark/<name>.yaml`` (its controllers'
        options among it)."""
        return compose("benchmark", [f"benchmark={name}"]).benchmark

    @classmethod
    def from_spec(cls, spec, *, filter: str = "ekf") -> Problem:
        """The problem a composed ``benchmark`` node describes, with ``filter``."""
        return cls.of(spec.system, filter=filter, timing=spec.timing, cost=spec.cost,
                      eval=spec.eval, data=spec.data, name=spec.name,
                      description=spec.description)

    def with_filter(self, filter: str) -> Problem:
        """The same problem with another filter (the same decision timing)."""
        return Problem.of(self.options["system"], **{**self._rest(), "filter": filter})

    def _rest(self) -> dict:
        return {**{k: v for k, v in self.options.items() if k != "system"}, "name": self.name,
                "description": self.description}

    @property
    def horizon(self) -> int:
        return int(self.eval.horizon)

    def config(self, step: str, settings: Mapping[str, Any] | None = None, *,
               groups: Mapping[str, str] | None = None) -> DictConfig:
        """``conf/<step>.yaml`` composed for this problem (its options of the groups the step
        has, then ``groups``: other group options, e.g. ``{"model": "bilinear_dmd"}``), with
        ``settings`` ({dotted key: value}; a mapping value replaces the node) set in it, each
        checked by the step's schema."""
        cfg = compose(step, [*_choices(self.options, step),
                             *(f"{g}={o}" for g, o in (groups or {}).items())])
        for key, value in (settings or {}).items():
            if OmegaConf.is_config(value):
                value = OmegaConf.to_container(value, resolve=True)
            try:
                OmegaConf.update(cfg, key, str(value) if isinstance(value, Path) else value,
                                 merge=False)
            except OmegaConfBaseException as exc:
                first = str(exc).splitlines()[0]
                raise ConfigError(f"{step}: {key}: {first}") from exc
        return cfg

    # -- the steps ----------------------------------------------------------------------------

    def dataset(self, out: Path | None = None, settings: Mapping | None = None) -> Path:
        """The method's CE dataset of this problem's data recipe (simulate), at ``out`` (None:
        its default name under ``data/``)."""
        return steps.simulate(self.config("simulate", {"out": out, **(settings or {})}))[0]

    def fit(self, dataset: Path, *, model: str = "dmd", out: Path | None = None,
            settings: Mapping | None = None) -> Path:
        """A closed-form model (``model=dmd|bilinear_dmd``) fitted to ``dataset`` (fit)."""
        return steps.fit(self.config("fit", {"data_path": dataset, "out": out,
                                             **(settings or {})}, groups={"model": model}))[0]

    def design(self, model: Path, *, readout: str = "lqr", out: Path | None = None,
               settings: Mapping | None = None) -> Path:
        """The gain file of ``model``'s ``readout`` under this problem's cost (design)."""
        return steps.design_gain(self.config("design", {
            "model_path": model, "out": out, "design.readout": readout, **(settings or {})}))[0]

    def train(self, dataset: Path, run_dir: Path, settings: Mapping | None = None, *,
              replace: bool = True, groups: Mapping[str, str] | None = None) -> dict:
        """The deep Koopman model trained on ``dataset`` in ``run_dir`` (train, its config
        :meth:`train_config`): its result (best checkpoint, gain, metrics, the checkpoint's
        monitor)."""
        cfg = self.train_config(dataset, settings, groups=groups)
        done = runs.finished_train(cfg, Path(run_dir))
        if done is not None:
            return done
        from deepksoc.pipeline import training  # Lightning's import (3–4 s) only where it trains

        return training.train(cfg, run_dir, replace=replace)

    def train_config(self, dataset: Path, settings: Mapping | None = None, *,
                     groups: Mapping[str, str] | None = None) -> DictConfig:
        """The train step's config of ``dataset`` (``groups``: other group options, e.g.
        ``{"callbacks": "closed_loop_best"}``): where the callbacks have the closed-loop
        validation, it runs this problem's evaluation's horizon, initial state and divergence
        bound unless ``settings`` say otherwise."""
        settings = dict(settings or {})
        cfg = self.config("train", {"train.data_path": dataset,
                                    "trainer.enable_progress_bar": False, **settings},
                          groups=groups)
        loop = (cfg.callbacks or {}).get("closed_loop")
        if loop is not None:
            own = {"horizon": self.horizon, "x0": self.eval.x0,
                   "divergence_bound": self.eval.divergence_bound}
            for name, value in own.items():
                key = f"callbacks.closed_loop.{name}"
                # a setting of the key, or of a node above it, is the caller's word
                if value is not None and not any(key == k or key.startswith(k + ".")
                                                 for k in settings):
                    loop[name] = value
        return cfg

    def search(self, kind: str, run_dir: Path, settings: Mapping | None = None) -> Path:
        """best.ckpt of the ``kind`` policy search (search): on episodes at most as long as the
        evaluation's horizon, validated over that horizon from the evaluation's x0."""
        base = self.config("search", groups={"search_policy": kind}).search
        episode = min(self.horizon, int(base.episode))
        cfg = self.config("search", {
            "search.x0": self.eval.x0.value, "search.episode": episode,
            "search.window": min(int(base.window), episode),
            "search.burn_in": int(base.burn_in) if self.horizon > int(base.episode) else 0,
            "search.val_horizon": self.horizon, "trainer.enable_progress_bar": False,
            **(settings or {})}, groups={"search_policy": kind})
        done = runs.finished_search(cfg, Path(run_dir))
        if done is not None:
            return done["best"]
        from deepksoc.pipeline import training  # Lightning's import only where it searches

        return training.search(cfg, run_dir, replace=True)["best"]

    def policy(self, option: str, name: str | None = None, settings: Mapping | None = None):
        """The controller of ``conf/policy/<option>.yaml`` built for this problem (its
        ``${eval.horizon}`` this problem's; ``settings``: {key of the node: value}), named
        ``name`` (default: the option)."""
        name = name or option
        return policies.build(self.policy_node(option, settings), system=self.system,
                              filter=self.filter, cost=self.cost, name=name)

    def fit_value(self, option: str, run_dir: Path, settings: Mapping | None = None) -> Path:
        """The fitted value file of ``conf/policy/<option>.yaml`` (an ``adp`` node) for this
        problem, made in ``run_dir`` (``value.pt``; :func:`deepksoc.policies.load` reads it):
        reused where its key (the node, the problem) is recorded finished there, and resumable
        (the fit keeps its rows in ``run_dir`` as it goes: a fit killed there resumes at its
        next row)."""
        run_dir = Path(run_dir)
        with _lock.held(run_dir, "fit_value"):
            node = self.policy_node(option, settings)
            key = cache.key("fit_value", {"node": config.container(node), **self.record()})
            out = run_dir / "value.pt"
            done = cache.finished(run_dir, "fit_value", key, replace=True,
                                  outputs=["value.pt", *(p.name for p in run_dir.glob("fit*.pt"))])
            if done is not None and out.is_file():
                log.info("fit_value: %s holds this fit; reusing it", run_dir)
                return out
            run_dir.mkdir(parents=True, exist_ok=True)
            partial = run_dir / f"fit-{key[:16]}.pt"  # a killed fit of this key resumes from it
            policy = self.policy(option, settings={**(settings or {}), "checkpoint": str(partial)})
            adp.save(policy, out)
            cache.mark(run_dir, "fit_value", key, {"value": out})
            # the kept rows, and the copy a killed write of the value left, are done with
            for stale in [*run_dir.glob("fit-*.pt"), *run_dir.glob(".value.pt.*.part")]:
                stale.unlink()
            log.info("fit_value: wrote %s", out)
            return out

    def fitted_policy(self, option: str, run_dir: Path, name: str | None = None):
        """The controller of an ``adp`` node (:meth:`fit_value`, its file loaded), ``name``d."""
        policy = policies.load(self.fit_value(option, run_dir), system=self.system)
        policy.name = name or option
        return policy

    def fits(self, option: str) -> bool:
        """Whether ``conf/policy/<option>.yaml`` is fitted (an ``adp`` node: :meth:`fit_value`)."""
        return adp.is_adp_node(self.policy_node(option))

    def tuned_policy(self, option: str, grid: Mapping[str, list], *, n_seeds: int,
                     name: str | None = None, settings: Mapping | None = None):
        """The controller of ``conf/policy/<option>.yaml`` (``settings`` set in it, as in
        :meth:`policy`) with the one setting of ``grid`` ({key: values}, e.g. ``{"probing": [0.1,
        1, 10]}``) whose mean realised cost over ``n_seeds`` validation seeds is least (a
        diverged seed counted as the worst: :func:`deepksoc.evaluation.tune`)."""
        key, values = tuning_grid(name or option, grid)
        settings = dict(settings or {})
        best, scores = evaluation.tune(
            self.system, self.filter, lambda v: self.policy(option, name, {**settings, key: v}),
            self.cost, evaluation.run_settings(self.eval), grid=list(values), n_seeds=n_seeds,
            horizon=self.horizon, statistic=np.mean, diverged=np.inf)
        log.info("%s: %s = %g on %d validation seeds (mean realised cost %s)", name or option,
                 key, best, n_seeds, ", ".join(f"{v:g}: {c:.4g}" for v, c in scores.items()))
        return self.policy(option, name, {**settings, key: best})

    def policy_node(self, option: str, settings: Mapping | None = None) -> DictConfig:
        """The node of ``conf/policy/<option>.yaml`` composed in this problem, ``settings`` set
        in it: what a policy built by :meth:`policy` is made of (and its cache key's part)."""
        cfg = self.config("evaluate", {f"policy.built.{k}": v for k, v in (settings or {}).items()},
                          groups={"+policy@policy.built": option})
        return cfg.policy.built

    def run_settings(self) -> dict:
        """The keyword arguments of :func:`deepksoc.evaluation.evaluate` this problem fixes."""
        return {**evaluation.run_settings(self.eval), "seed": int(self.eval.seed),
                "filter": self.filter, "cost": self.cost}

    def evaluate(self, pols: Mapping, *, n_seeds: int | None = None, horizon: int | None = None,
                 progress: bool = False, **changes) -> evaluation.Evaluation:
        """Every policy of ``pols`` in closed loop with this problem's plant, filter and cost
        on its evaluation's seeds (``n_seeds``, ``horizon``: other sizes; ``changes``: other
        run settings, e.g. ``posterior="pf"``)."""
        return evaluation.evaluate(
            self.system, dict(pols), n_seeds=int(n_seeds or self.eval.n_seeds),
            horizon=int(horizon or self.horizon), progress=progress,
            **{**self.run_settings(), **changes})

    def record(self) -> dict:
        """What an evaluation of this problem depends on besides its policies (a cache key's
        settings): the system, the filter, the cost and the evaluation's settings."""
        return {"system": self.system.params(), "filter": self.filter.params(),
                "cost": self.cost.record(), "eval": config.container(self.eval)}

    def tuned_soc_lqr(self, lifted: Mapping, *, n_seeds: int, grid, chosen: dict,
                      horizon: int | None = None) -> dict:
        """SOC-LQR of each lifted model of ``lifted`` ({kind: model}) at the uncertainty weight
        w of ``grid`` that is best on ``n_seeds`` validation seeds of ``horizon`` steps (the
        evaluation's by default; :mod:`deepksoc.evaluation.tuning`)."""
        return evaluation.tuned_soc_lqr(
            self.system, self.filter, dict(lifted), self.cost, evaluation.run_settings(self.eval),
            n_seeds=n_seeds, horizon=int(horizon or self.horizon), grid=list(grid),
            chosen=chosen)


def _choices(options: Mapping[str, str], step: str) -> list[str]:
    """The ``group=option`` choices of ``options`` that ``conf/<step>.yaml`` has groups for."""
    have = _groups_of(step)
    return [f"{g}={o}" for g, o in options.items() if g in have]


def finished_evaluation(path: Path, key: str) -> evaluation.Evaluation | None:
    """The evaluation saved at ``path`` if it records ``key`` (:mod:`.cache`), else None."""
    path = Path(path)
    if path.is_file():
        saved = evaluation.load_evaluation(path)
        if cache.recorded(saved.meta) == key:
            log.info("reusing the evaluation in %s", path)
            return saved
    return None


def cached_evaluation(path: Path, key: str, run: Callable[[], evaluation.Evaluation]
                      ) -> evaluation.Evaluation:
    """The evaluation saved at ``path`` if it records ``key`` (:func:`finished_evaluation`),
    else ``run()``'s, saved there with its key and the seconds ``run()`` took
    (``meta["seconds"]``: what the benchmark's schedule and docs/speed.md read), atomically."""
    saved = finished_evaluation(path, key)
    if saved is not None:
        return saved
    start = time.perf_counter()
    ev = run()
    ev = dataclasses.replace(ev, meta={**ev.meta, cache.KEY: key,
                                       "seconds": time.perf_counter() - start})
    evaluation.save_evaluation(ev, path)
    return ev


def evaluation_key(problem: Problem, controller: str, made, *, n_seeds: int, horizon: int,
                   files=()) -> str:
    """The key of ``controller``'s evaluation on ``problem``: what made it (``made``: its
    policy node, or the method's settings), the problem's record, the sizes, and the files its
    policy was loaded from (models, gains, checkpoints) by content."""
    inputs = {}
    for i, path in enumerate(files):
        if path is None:
            continue
        inputs[f"file{i}"] = cache.digest(path)
        gain = models.gain_path_for(path)
        if gain.is_file():
            inputs[f"file{i}:gain"] = cache.digest(gain)
    return cache.key("evaluation", {"controller": controller, "made": made, **problem.record(),
                                    "n_seeds": n_seeds, "horizon": horizon}, inputs=inputs)


def tuning_grid(name: str, grid: Mapping) -> tuple[str, list]:
    """(the setting, its values) of controller ``name``'s ``benchmark.tuned`` grid: one setting,
    at least one value, each a number."""
    if len(grid) != 1:
        raise ConfigError(f"benchmark.tuned.{name}: one setting is tuned at a time, got "
                          f"{list(grid)}")
    (key, values), = grid.items()
    values = list(values)
    if not values:
        raise ConfigError(f"benchmark.tuned.{name}.{key}: no value to try")
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ConfigError(f"benchmark.tuned.{name}.{key}: the values tried are numbers, got "
                              f"{v!r}")
    return key, values
