"""Structured-config schemas: the type of every key of the entry points' own nodes, so that a
mistyped or ill-typed override fails at composition with the key's name. They hold no defaults
(every field is ``MISSING``): the YAML files in ``conf/`` are the one home of each value. The
one exception is ``system`` of the steps that read a file recording its system (fit, design,
train, evaluate): None when no option is chosen (``- system: null`` in their defaults).

Choice fields are Enums (OmegaConf checks them by name). Groups whose content is an object
built by ``_target_`` whose class checks its own keys (system, filter, cost, policies, input
signals, trainer, logger, callbacks) are typed ``Any``: a key is written in the class's
signature and given its value in YAML, not restated here.

:func:`register` puts them in Hydra's config store; the two composers call it (the command
lines' ``@hydra.main``, through :mod:`deepksoc.cli._entry`, and :func:`deepksoc.pipeline.compose`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

from deepksoc import checks
from deepksoc.errors import ConfigError
from deepksoc.options import (
    Activation,
    BatchBy,
    Fallback,
    InitialState,
    PolicyClass,
    Posterior,
    ReadoutKind,
)


def _node(cls):
    return field(default_factory=cls)


@dataclass
class DataSchema:
    name: str = MISSING
    n_traj: int = MISSING
    horizon: int = MISSING
    seed: int = MISSING
    recipe: Any = MISSING
    input: Any = MISSING
    initial_mean: Any = MISSING
    initial_cov: Any = MISSING


@dataclass
class SimulateSchema:
    system: Any = MISSING
    filter: Any = MISSING  # conf/filter/*.yaml, built by _target_
    data: DataSchema = _node(DataSchema)
    out: str | None = MISSING
    compile: Any = MISSING  # true, false, "auto", or null (the library's choice)
    threads: int | None = MISSING


@dataclass
class DMDSchema:
    _target_: str = MISSING
    observables: list[str] = MISSING
    constant: bool = MISSING
    ridge: float = MISSING
    scale: bool = MISSING


@dataclass
class FitSchema:
    system: Any = None
    model: DMDSchema = _node(DMDSchema)
    data_path: str = MISSING
    out: str | None = MISSING
    overwrite: bool = MISSING
    allow_system_mismatch: bool = MISSING
    threads: int | None = MISSING


@dataclass
class RiccatiOptions:
    iterations: int = MISSING
    rtol: float = MISSING


@dataclass
class LQROptions:
    _target_: str = MISSING  # the read-out's class (deepksoc.policies.lifted.LiftedPolicy)


@dataclass
class SDREOptions:
    _target_: str = MISSING
    fallback: Fallback = MISSING
    iterations: int = MISSING
    rtol: float = MISSING


@dataclass
class ILQROptions:
    _target_: str = MISSING
    horizon: int = MISSING
    iterations: int = MISSING


@dataclass
class FiniteHorizonOptions:
    _target_: str = MISSING
    horizon: int = MISSING
    terminal_Q: Any = MISSING  # null (the cost's Q), a number or a matrix: checked by the cost


@dataclass
class DesignCheckOptions:
    horizon: int = MISSING
    beliefs: int = MISSING
    max_gap: float = MISSING


@dataclass
class DesignOptions:
    discount: float | None = MISSING
    readout: ReadoutKind = MISSING
    lqr: LQROptions = _node(LQROptions)
    sdre: SDREOptions = _node(SDREOptions)
    ilqr: ILQROptions = _node(ILQROptions)
    finite_horizon: FiniteHorizonOptions = _node(FiniteHorizonOptions)
    check: DesignCheckOptions = _node(DesignCheckOptions)
    strict: bool = MISSING


@dataclass
class DesignSchema:
    system: Any = None
    cost: Any = MISSING  # conf/cost/*.yaml, built by _target_ (deepksoc.costs.Cost)
    riccati: RiccatiOptions = _node(RiccatiOptions)
    design: DesignOptions = _node(DesignOptions)
    model_path: str = MISSING
    out: str | None = MISSING
    allow_system_mismatch: bool = MISSING
    overwrite: bool = MISSING
    threads: int | None = MISSING


@dataclass
class EvalSchema:
    n_seeds: int = MISSING
    horizon: int = MISSING
    seed: int = MISSING
    truncation: float | None = MISSING
    x0: InitialState = MISSING
    policies: list[str] = MISSING
    model: str | None = MISSING
    models: dict[str, str] = MISSING
    redesign: bool = MISSING
    progress: bool | None = MISSING
    allow_filter_mismatch: bool = MISSING
    posterior: Posterior = MISSING
    particles: int | None = MISSING
    divergence_bound: float | None = MISSING
    kernel_cache: str | None = MISSING
    figures: bool = MISSING


@dataclass
class EvaluateSchema:
    system: Any = None
    filter: Any = MISSING
    cost: Any = MISSING
    riccati: RiccatiOptions = _node(RiccatiOptions)
    eval: EvalSchema = _node(EvalSchema)
    policy: Any = MISSING  # {name: conf/policy/<name>.yaml node}, built by _target_
    out_dir: str | None = MISSING
    compile: Any = MISSING
    allow_system_mismatch: bool = MISSING
    overwrite: bool = MISSING
    threads: int | None = MISSING


@dataclass
class DeepSchema:
    _target_: str = MISSING
    latent_dim: int = MISSING
    width: int = MISSING
    depth: int = MISSING
    activation: Activation = MISSING
    constant: bool = MISSING
    bilinear: bool = MISSING
    horizon: int = MISSING
    discount: float = MISSING
    w_prediction: float = MISSING
    w_latent: float = MISSING
    w_stab: float = MISSING
    stab_margin: float = MISSING
    riccati_iters: int = MISSING
    optimizer: Any = MISSING
    scheduler: Any = MISSING


@dataclass
class WindowsSchema:
    _target_: str = MISSING
    horizon: int = MISSING
    batch_size: int = MISSING
    val_fraction: float = MISSING
    seed: int = MISSING
    segment: int | None = MISSING
    stride: int = MISSING
    num_workers: int = MISSING
    batch_by: BatchBy = MISSING


@dataclass
class TrainOptions:
    data_path: str | None = MISSING
    seed: int = MISSING
    init_from_dmd: bool = MISSING
    resume: str | None = MISSING
    objective: str = MISSING


@dataclass
class TrainSchema:
    system: Any = None
    filter: Any = MISSING
    data: DataSchema = _node(DataSchema)
    model: DeepSchema = _node(DeepSchema)
    datamodule: WindowsSchema = _node(WindowsSchema)
    trainer: Any = MISSING  # lightning.Trainer's arguments, passed unchanged
    logger: Any = MISSING
    callbacks: Any = MISSING
    cost: Any = MISSING
    riccati: RiccatiOptions = _node(RiccatiOptions)
    design: DesignOptions = _node(DesignOptions)
    train: TrainOptions = _node(TrainOptions)
    allow_system_mismatch: bool = MISSING
    overwrite: bool = MISSING
    threads: int | None = MISSING


@dataclass
class PolicySearchSchema:
    _target_: str = MISSING
    policy: PolicyClass = MISSING
    width: int = MISSING
    depth: int = MISSING
    lr: float = MISSING
    features: Any = None  # the MLP's feature map node (_target_); null: η (the affine class has none)


@dataclass
class SearchOptions:
    n_seeds: int = MISSING
    window: int = MISSING
    burn_in: int = MISSING
    episode: int = MISSING
    steps_per_epoch: int = MISSING
    val_seeds: int = MISSING
    val_horizon: int = MISSING
    val_seed: int = MISSING
    seed: int = MISSING
    x0: InitialState = MISSING
    truncation: float | None = MISSING
    cost_cap: float = MISSING
    base: Any = MISSING  # a conf/policy option's name, a policy node, or null
    resume: str | None = MISSING


@dataclass
class SearchSchema:
    system: Any = MISSING
    filter: Any = MISSING
    cost: Any = MISSING
    search_policy: PolicySearchSchema = _node(PolicySearchSchema)
    trainer: Any = MISSING
    logger: Any = MISSING
    callbacks: Any = MISSING
    search: SearchOptions = _node(SearchOptions)
    allow_system_mismatch: bool = MISSING
    overwrite: bool = MISSING
    threads: int | None = MISSING


@dataclass
class DemoOptions:
    system: str = MISSING  # conf/system option
    data: str = MISSING    # conf/data option of the CE data
    n_seeds: int | None = MISSING
    horizon: int | None = MISSING
    out_dir: str = MISSING
    data_dir: str = MISSING
    cost: str = MISSING
    deep_epochs: int = MISSING
    filters: list[str] = MISSING
    figures: bool = MISSING  # eval.figures of each filter's evaluation
    simulate: Any = MISSING  # settings of the simulate step's config (nested keys)
    train: Any = MISSING  # settings of the train step's config (nested keys)


@dataclass
class DemoSchema:
    demo: DemoOptions = _node(DemoOptions)


@dataclass
class BenchmarkOptions:
    name: str = MISSING
    description: str = MISSING
    system: str = MISSING    # conf/system option
    eval: str = MISSING      # conf/eval option
    cost: str = MISSING      # conf/cost option
    data: str = MISSING      # conf/data option of the method's CE data
    timing: str = MISSING    # conf/timing option
    filters: list[str] = MISSING
    n_seeds: int = MISSING
    mpc_seeds: int = MISSING
    val_seeds: int = MISSING
    weights: list[float] = MISSING
    deep_epochs: int = MISSING
    deep_callbacks: str = MISSING
    train: Any = MISSING  # settings of every deep model's training (nested keys of conf/train.yaml)
    search_epochs: int = MISSING
    search: Any = MISSING  # settings of both policy searches (nested keys of conf/search.yaml)
    floor: float | None = MISSING
    controllers: list[str] = MISSING
    policies: dict[str, str] = MISSING  # controller name -> conf/policy option
    # controller -> {its setting: values}; numbers, an integer setting's integers (the nodes)
    tuned: dict[str, dict[str, list[Any]]] = MISSING
    lookahead: str = MISSING  # conf/policy option lookahead_lifted is built from
    lookahead_design: str = MISSING  # the SOC design whose lifted value is lookahead_lifted's tail


@dataclass
class BenchmarkSchema:
    benchmark: BenchmarkOptions = _node(BenchmarkOptions)
    out_dir: str | None = MISSING
    threads: int | None = MISSING
    workers: Any = MISSING  # "auto" or a count: deepksoc.benchmark.resolve_workers
    compose_cache: str | None = MISSING  # a folder the step configs' compositions are kept in across runs


# The range of every number the schemas hold, by its key in the composed config: checked on the
# composed config of every step (:func:`check_ranges`, called by deepksoc.pipeline.compose and
# the command lines), so a value out of it is refused naming its key before anything runs, be it
# an override or a YAML file's. null, where the schema allows it, has the meaning its YAML
# comment gives. Rules: COUNT counts from 1, COUNT0 from 0 (a seed, a number of workers, epochs
# where 0 skips the step), POSITIVE and NONNEGATIVE are finite reals, FRACTION lies in (0, 1),
# DISCOUNT in (0, 1].
COUNT, COUNT0, POSITIVE, NONNEGATIVE, FRACTION, DISCOUNT = (
    "count", "count0", "positive", "nonnegative", "fraction", "discount")
RANGES = {
    **dict.fromkeys(("data.n_traj", "data.horizon", "datamodule.batch_size", "datamodule.horizon",
                     "datamodule.segment", "datamodule.stride", "demo.n_seeds", "demo.horizon",
                     "design.check.beliefs", "design.check.horizon",
                     "design.finite_horizon.horizon", "design.ilqr.horizon",
                     "design.ilqr.iterations", "design.sdre.iterations", "eval.horizon",
                     "eval.n_seeds", "eval.particles", "model.horizon", "model.riccati_iters",
                     "model.width", "model.depth", "riccati.iterations", "search.episode",
                     "search.n_seeds", "search.steps_per_epoch", "search.val_horizon",
                     "search.val_seeds", "search.window", "benchmark.n_seeds",
                     "benchmark.mpc_seeds", "benchmark.val_seeds", "threads"), COUNT),
    **dict.fromkeys(("data.seed", "datamodule.seed", "datamodule.num_workers", "eval.seed",
                     "search.seed", "search.val_seed", "train.seed", "search.burn_in",
                     "model.latent_dim", "search_policy.depth", "search_policy.width",
                     "demo.deep_epochs",
                     "benchmark.deep_epochs", "benchmark.search_epochs"), COUNT0),
    **dict.fromkeys(("design.sdre.rtol", "riccati.rtol", "eval.divergence_bound",
                     "eval.truncation", "search.truncation", "search.cost_cap",
                     "search_policy.lr"), POSITIVE),
    **dict.fromkeys(("design.check.max_gap", "model.ridge", "model.stab_margin",
                     "model.w_latent", "model.w_prediction", "model.w_stab", "benchmark.floor"),
                    NONNEGATIVE),
    "datamodule.val_fraction": FRACTION,
    **dict.fromkeys(("design.discount", "model.discount"), DISCOUNT),
}


def check_ranges(cfg) -> None:
    """Refuse a number of ``cfg`` (a composed config) outside its :data:`RANGES` rule, naming
    its key (:class:`~deepksoc.errors.ConfigError`); keys the config lacks, unset (``???``) or
    null are left to their step."""
    for key, rule in RANGES.items():
        parent, _, leaf = key.rpartition(".")
        node = OmegaConf.select(cfg, parent) if parent else cfg
        if node is None or not OmegaConf.is_dict(node) or leaf not in node.keys() \
                or OmegaConf.is_missing(node, leaf):
            continue
        value = node[leaf]
        if value is None:
            continue
        if rule in (COUNT, COUNT0):
            (checks.positive_int if rule == COUNT else checks.count)(key, value)
        elif rule in (POSITIVE, NONNEGATIVE):
            checks.finite_number(key, value, minimum=0, strict=rule == POSITIVE)
        else:
            ok = checks.finite_number(key, value, minimum=0, strict=True)
            if not (ok < 1 if rule == FRACTION else ok <= 1):
                raise ConfigError(f"{key} must be in (0, {'1)' if rule == FRACTION else '1]'}, "
                                  f"got {value!r}")


SCHEMAS = {"simulate_schema": SimulateSchema, "benchmark_schema": BenchmarkSchema, "fit_schema": FitSchema,
           "design_schema": DesignSchema, "evaluate_schema": EvaluateSchema,
           "train_schema": TrainSchema, "demo_schema": DemoSchema, "search_schema": SearchSchema}


def register() -> None:
    """Store every schema in Hydra's config store (idempotent: a schema stored already is not
    converted again, which every composition would otherwise pay)."""
    cs = ConfigStore.instance()
    for name, node in SCHEMAS.items():
        if f"{name}.yaml" not in cs.repo:
            cs.store(name=name, node=node)
