"""The steps that need no Lightning: simulate, fit, design, evaluate.

Each takes its entry point's composed config (:func:`deepksoc.pipeline.compose`, Hydra's, or a
:class:`~deepksoc.pipeline.problem.Problem`'s), builds the system, the filter and the cost once,
and hands the objects to the library. Each reuses what the same inputs, settings and code made
before (:mod:`.cache`: the key recorded in a dataset's, a model's or a gain's metadata, or in
an evaluation folder's ``step.json``).
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import torch
from hydra.utils import get_class
from omegaconf import DictConfig

from deepksoc import (
    _lock,
    costs,
    design,
    design_check,
    evaluation,
    filters,
    info_state,
    models,
    policies,
    systems,
    threads,
)
from deepksoc import data as datasets
from deepksoc._faults import checkpoint as kill_point
from deepksoc.config import compile_kwargs, container, instantiate, plain, require_complete
from deepksoc.costs import Cost
from deepksoc.errors import ConfigError, DatasetError, ModelFileError
from deepksoc.pipeline import cache

log = logging.getLogger("deepksoc.pipeline")


# -- simulate ------------------------------------------------------------------------------

@threads.of_config
def simulate(cfg: DictConfig) -> tuple[Path, datasets.Dataset]:
    """Run the data config's recipe from its seed and write the dataset atomically; its
    metadata records the system, the filter and the whole data config (recipe, signals, seed).
    A dataset at the target that records all of them already is returned as it is."""
    require_complete(cfg, "deepksoc.simulate")
    system = systems.build(cfg.system)
    filt = filters.build(cfg.filter, system).certainty_equivalent()
    d = cfg.data
    out = Path(cfg.out or datasets.default_path(system.name, d, filt))
    with _lock.held(out, "simulate", folder=False):
        meta = {"system": system.params(), "filter": filt.params(), "data": container(d),
                "seed": int(d.seed), "mode": "certainty-equivalence"}
        meta[cache.KEY] = cache.key("simulate", meta)
        done = _existing_dataset(out, meta[cache.KEY])
        if done is not None:
            log.info("simulate: %s already holds this dataset (its recorded key: the same system, "
                     "filter, data config and code); reusing it", out)
            return out, done
        log.info("simulate: system %s, %s, data=%s (recipe %s), %d trajectories x %d steps, seed %d",
                 system.name, filt.describe(), d.name, d.recipe._target_.rsplit(".", 1)[-1],
                 d.n_traj, d.horizon, d.seed)
        start = time.perf_counter()
        result = datasets.generate(system, d, filter=filt, **compile_kwargs(cfg))
        elapsed = time.perf_counter() - start
        log.info("CE rollouts done in %.2f s", elapsed)
        kill_point("simulate.rollouts")
        path = datasets.save(out, result.eta, result.u, {**meta, "rollout_seconds": round(elapsed, 3)})
        log.info("wrote %s (%.1f MB)", path, path.stat().st_size / 1e6)
        return path, datasets.load(path)


def _existing_dataset(path: Path, key: str) -> datasets.Dataset | None:
    if not path.is_file():
        return None
    try:
        ds = datasets.load(path)
    except DatasetError:
        return None  # broken or foreign: written anew
    return ds if cache.recorded(ds.meta) == key else None


# -- fit -----------------------------------------------------------------------------------

def model_tag(settings: dict, kind: str = "dmd") -> str:
    """What tells closed-form models apart, for their file names: the kind (``dmd`` for the
    paper's plain Ψ = [η; 1]), then ``+<observable>`` for each extra one, ``-ridge<r>``,
    ``-noconst``, ``-unscaled``."""
    tag = kind + "".join(f"+{o}" for o in settings["observables"])
    if settings["ridge"]:
        tag += f"-ridge{settings['ridge']:g}"
    if not settings["constant"]:
        tag += "-noconst"
    if not settings["scale"]:
        tag += "-unscaled"
    return tag


def default_model_path(data_path, tag: str) -> Path:
    p = Path(data_path)
    return p.parent / "models" / f"{tag}-{p.stem}.pt"


@threads.of_config
def fit(cfg: DictConfig) -> tuple[Path, models.LiftedModel]:
    """Fit the closed-form model of ``cfg.model`` (DMD) to ``cfg.data_path`` and save it; the
    model records its dataset (path and checksums), its fit settings, system and filter. The
    file at the target is reused when it records the same; one fitted otherwise is refused
    unless ``overwrite``."""
    require_complete(cfg, "deepksoc.fit")
    if not _is_closed_form(cfg.model._target_):
        raise ConfigError(f"model: python -m deepksoc.fit fits closed-form models (model=dmd or "
                          f"model=bilinear_dmd), got {cfg.model._target_}; the deep model is "
                          f"trained by python -m deepksoc.train")
    fit_model = instantiate(cfg.model, "model", _convert_="all")
    kind = fit_model.kind
    ds = datasets.load(cfg.data_path)
    system = systems.of_config_or_file(cfg.system, ds.meta.get("system"),
                                       f"dataset {cfg.data_path}",
                                       allow=bool(cfg.allow_system_mismatch))
    filt = ds.filter  # the model is of the dataset's CE dynamics: it remembers their filter
    settings = {k: v for k, v in container(cfg.model).items() if not k.startswith("_")}
    out = Path(cfg.out) if cfg.out else default_model_path(cfg.data_path, model_tag(settings, kind))
    with _lock.held(out, "fit", folder=False):
        meta = {"dataset": str(cfg.data_path), "dataset_sha256": ds.meta.get("sha256", {}),
                "system": system.params(), "filter": filt.params(), "fit": settings}
        if kind != "dmd":  # (a linear DMD file records no kind here: its meta stays as it was)
            meta["fit_kind"] = kind
        meta[cache.KEY] = cache.key("fit", {"fit": settings, "kind": kind, "system": system.params(),
                                            "filter": filt.params()},
                                    inputs={"dataset": ds.meta.get("sha256", {})})
        if out.exists():
            existing = _existing_model(out)
            if existing is not None and cache.recorded(existing.meta) == meta[cache.KEY]:
                log.info("fit: %s already holds this fit (same settings, same dataset, same code); "
                         "reusing it", out)
                return out, existing
            if not cfg.overwrite:
                _refuse_other_fit(out, existing, settings, str(cfg.data_path), kind)
        start = time.perf_counter()
        model = fit_model(ds.eta, ds.u)
        log.info("fitted %s (%s) to %s (%s): %d trajectories x %d steps, lifted dimension %d, %.2f s",
                 model.kind, model_tag(settings, kind), cfg.data_path, filt.describe(), ds.n_traj,
                 ds.horizon, model.lifted_dim, time.perf_counter() - start)
        models.save_model(model, out, meta)
        model.meta = meta
        log.info("wrote %s", out)
        return out, model


def _is_closed_form(target: str) -> bool:
    """Whether ``model._target_`` names a closed-form fit (:class:`deepksoc.models.DMDFit`)."""
    try:
        cls = get_class(target)
    except Exception:  # noqa: BLE001 - an import that fails: no class, refused below by name
        return False
    return isinstance(cls, type) and issubclass(cls, models.DMDFit)


def _existing_model(path: Path):
    try:
        return models.load_model(path)
    except ModelFileError:
        return None


def _refuse_other_fit(out: Path, existing, settings: dict, dataset: str, kind: str) -> None:
    """An existing model file fitted with other settings or to other data is not replaced silently."""
    if existing is None:
        raise ConfigError(f"out={out}: exists and is no model file this step wrote; choose "
                          f"another out= or set overwrite=true")
    before = (existing.meta.get("fit"), existing.meta.get("dataset"), existing.kind)
    if before != (settings, dataset, kind):
        raise ConfigError(f"out={out}: holds a {before[2]} model fitted with {before[0]} to "
                          f"{before[1]}; this fit is {kind} {settings} to {dataset}. Choose "
                          f"another out= or set overwrite=true to replace it")


# -- design --------------------------------------------------------------------------------

@threads.of_config
def design_gain(cfg: DictConfig) -> tuple[Path, design.readouts.Design]:
    """Design the read-out ``cfg.design.readout`` of ``cfg.model_path`` under ``cfg.cost`` and
    write it beside the model (its gain file); a gain there designed for the same model file,
    cost and settings is returned as it is, one designed otherwise is refused unless
    ``overwrite`` (as fit does)."""
    require_complete(cfg, "deepksoc.design")
    cost = costs.build(cfg.cost)
    node = container(cfg.design)
    options = design.readouts.record(node)
    model = models.load_model(cfg.model_path)
    system = systems.of_config_or_file(cfg.system, models.recorded_system(model),
                                       f"model {cfg.model_path}",
                                       allow=bool(cfg.allow_system_mismatch))
    out = Path(cfg.out) if cfg.out else models.gain_path_for(cfg.model_path)
    with _lock.held(out, "design", folder=False):
        key = cache.key("design", {"cost": cost.record(), "design": options,
                                   "system": system.params()},
                        inputs={"model": cache.digest(cfg.model_path)})
        existing = _existing_gain(out, cfg.model_path)
        same = existing is not None and cache.recorded(existing) == key
        if same:
            log.info("design: %s already holds this design; reusing it", out)
            return out, design.readouts.Design(K=existing["K"], P=existing["P"],
                                               report=existing["report"],
                                               schedule=existing.get("schedule"))
        # designed before the file is looked at, so a bad cost or model is named before a collision
        result = policies.readouts.design(model, cost, options)
        result.report["ce_check"] = checked_design(model, system, cost, options, result, node,
                                                   str(cfg.model_path))
        # the gain beside a model refitted since is of no use to anyone: replaced, not refused; so
        # is one of the same design made by other code (another deepksoc or torch)
        stale = existing is None and out == models.gain_path_for(cfg.model_path) and _is_gain(out)
        older = existing is not None and (existing.get("cost"), existing.get("design")) == (
            cost.record(), options)
        if out.exists() and not stale and not older and not cfg.overwrite:
            if existing is None:
                raise ConfigError(f"out={out}: exists and is no gain of {cfg.model_path}; choose "
                                  f"another out= or set overwrite=true")
            raise ConfigError(f"out={out}: holds a gain designed for {existing.get('cost')} with "
                              f"{existing.get('design')}; this design is for {cost.record()} with "
                              f"{options}. Choose another out= or set overwrite=true to replace it")
        models.save_gain(out, result.K, result.P, result.report, cost.record(), options,
                         cfg.model_path, schedule=result.schedule, key=key)
        log.info("designed the %s read-out of %s (%s weighting, w = %g); wrote %s",
                 options.get("readout", "lqr"), cfg.model_path, cost.weighting.value,
                 cost.uncertainty_weight, out)
        return out, result


def checked_design(model, system, cost: Cost, options: dict, result, node: dict,
                   what: str, dataset: str | None = None) -> dict:
    """:func:`deepksoc.design_check.ce_gap` of a design, judged by ``design.check`` and
    ``design.strict``: from beliefs drawn (seeded) from ``dataset`` or the model's recorded one
    where it is at hand, else from the system's prior."""
    check = node["check"]  # conf/design/default.yaml: the settings' one home
    horizon = int(check["horizon"])
    if result.schedule is not None:
        horizon = min(horizon, result.schedule.shape[0])
    policy = policies.readouts.policy(model, result, cost, options)
    filt = models.recorded_filter(model) or filters.PAPER_FILTER
    eta0, source = _check_beliefs(model, system, int(check["beliefs"]), dataset)
    online = options.get("readout", "lqr") != "lqr"
    baseline = policies.SOCLQR(model, result.K, cost) if online and result.schedule is None \
        else None
    gap = design_check.ce_gap(policy, model, system, filt, cost, eta0, horizon=horizon,
                              baseline=baseline)
    gap["beliefs_from"] = source
    return design_check.judged(gap, max_gap=float(check["max_gap"]), strict=bool(node["strict"]),
                               what=f"design of {what} ({options.get('readout', 'lqr')})")


def _check_beliefs(model, system, count: int, dataset: str | None):
    """(η (b, d), where from): ``count`` beliefs of the dataset, else the prior's."""
    path = dataset or model.meta.get("dataset")
    if path and Path(path).is_file():
        eta = datasets.load(path).eta
        g = torch.Generator().manual_seed(0)
        flat = eta.reshape(-1, eta.shape[-1])
        pick = torch.randint(0, flat.shape[0], (count,), generator=g)
        return flat[pick].double(), f"dataset {path}"
    prior = info_state.encode(system.initial_mean[None], system.initial_cov[None])
    return prior.double(), "the system's prior"


def _is_gain(path: Path) -> bool:
    try:
        models.load_gain(path)
    except ModelFileError:
        return False
    return True


def _existing_gain(path: Path, model_path) -> dict | None:
    if not path.is_file():
        return None
    try:
        return models.load_gain(path, model_path=model_path)
    except ModelFileError:
        return None


# -- evaluate ------------------------------------------------------------------------------

# settings that change how an evaluation reports, not what it computes
EVALUATE_IGNORES = ("eval.progress", "out_dir")
MODEL_PATHS = ("eval.model", "eval.models")  # keyed by the files' digests (``_files``) instead


@threads.of_config
def evaluate(cfg: DictConfig, out_dir: str | Path | None = None, *, replace: bool = False):
    """Closed-loop Monte Carlo of the configured policies; results.csv, summary.md, the figures
    (with ``eval.figures``) and evaluation.json into ``out_dir`` (``cfg.out_dir`` if not
    given). A folder marked finished by the same config and the same model files returns its
    evaluation; one of another config is refused, or cleared with ``replace``. Returns
    (Evaluation, paths)."""
    require_complete(cfg, "deepksoc.evaluate")
    out = Path(out_dir or cfg.get("out_dir") or "")
    if not str(out) or str(out) == ".":
        raise ConfigError("evaluate: no out_dir: give out_dir=... (the command line uses its "
                          "Hydra run folder)")
    with _lock.held(out, "evaluate"):
        e = cfg.eval
        model_paths = dict(plain(e.models))
        if e.model:
            model_paths = {"soc_lqr": e.model, **model_paths}
        system = _evaluated_system(cfg.system, model_paths)
        filt = filters.build(cfg.filter, system)
        cost = costs.build(cfg.cost)
        # checked here so that a bad weight is named by its key before any policy is built
        cost.state_weight(system.state_dim), cost.input_weight(system.input_dim)
        pols = policies.evaluation_policies(
            cfg.policy, list(e.policies), model_paths, system=system, filter=filt, cost=cost,
            allow_system_mismatch=bool(cfg.allow_system_mismatch), redesign=bool(e.redesign))
        unused = tuple(f"policy.{name}" for name in cfg.policy if name not in e.policies)
        # the model files by their content, not their paths: the same models moved or copied
        # elsewhere are the same evaluation
        key = cache.key("evaluate", cfg, ignore=EVALUATE_IGNORES + unused + MODEL_PATHS,
                        inputs=_files(model_paths))
        # a marker written before that (2026-12-24) keyed the paths too: the same paths, the same run
        path_key = cache.key("evaluate", cfg, ignore=EVALUATE_IGNORES + unused,
                             inputs=_files(model_paths))
        paths = {"summary": out / "summary.md", **evaluation.result_figures(out, bool(e.figures)),
                 "results": out / "results.csv", "evaluation": out / evaluation.EVALUATION_FILE}
        if cache.finished(out, "evaluate", key, replace=replace or bool(cfg.overwrite),
                          outputs=[p.name for p in paths.values()], older=[path_key]):
            log.info("evaluate: %s holds this evaluation already; reusing it", out)
            return evaluation.load_evaluation(paths["evaluation"]), paths
        # results.csv marks a finished run: an older one must not vouch for this run if it dies
        paths["results"].unlink(missing_ok=True)
        log.info("evaluate: system %s, %s, policies %s, seeds %d..%d x %d steps, true x0 %s, "
                 "posterior %s", system.name, filt.describe(), ", ".join(pols), e.seed,
                 e.seed + e.n_seeds - 1, e.horizon, e.x0.value, e.posterior.value)
        start = time.perf_counter()
        progress = on_terminal() if e.progress is None else bool(e.progress)
        ev = evaluation.evaluate(
            system, pols, n_seeds=int(e.n_seeds), horizon=int(e.horizon), seed=int(e.seed),
            filter=filt, cost=cost, progress=progress, **evaluation.run_settings(e),
            **compile_kwargs(cfg))
        log.info("closed loops done in %.1f s; diverged: %s", time.perf_counter() - start,
                 {k: len(v) for k, v in ev.diverged.items()})
        kill_point("evaluate.loops")
        evaluation.write_results(ev, out, threshold=getattr(system, "threshold", None),
                                 title=f"{system.name}, {filt.describe()}: {e.n_seeds} seeds x "
                                       f"{e.horizon} steps", figures=bool(e.figures))
        evaluation.save_evaluation(ev, paths["evaluation"])
        cache.mark(out, "evaluate", key, paths)
        log.info("wrote %s", ", ".join(str(p) for p in paths.values()))
        return ev, paths


def _evaluated_system(node, model_paths: dict):
    """The configured system; where none is chosen, the one the first model file records (each
    model is then checked against it as it loads), or :data:`deepksoc.systems.DEFAULT`."""
    if node is not None:
        return systems.build(node)
    for name, path in model_paths.items():
        record = policies.load(path).record.system
        system = systems.from_record(record, f"eval.models.{name}: {path}")
        log.info("evaluate: system %s, as %s records", system.name, path)
        return system
    return systems.build(systems.default_node())


def _files(model_paths: dict) -> dict[str, str]:
    """The model files an evaluation reads (and their gains), by content."""
    return {f"{kind}:{name}": cache.digest(p) for name, path in model_paths.items()
            for kind, p in (("model", path), ("gain", models.gain_path_for(path)))}


def on_terminal() -> bool:
    """Progress bars only where someone watches: a terminal, not a pipe or a log file."""
    return sys.stderr.isatty()
