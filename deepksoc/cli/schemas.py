"""Structured-config schemas: a mistyped or ill-typed override fails at start with the key's name.

Groups whose content is an object built by ``_target_`` (system, input signals)
are typed ``Any`` here: their keys are checked by the class they build.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


@dataclass
class DataSchema:
    name: str = MISSING
    n_traj: int = MISSING
    horizon: int = MISSING
    seed: int = 0
    input: Any = MISSING
    initial_mean: Any = MISSING
    initial_cov: Any = MISSING


@dataclass
class SimulateSchema:
    system: Any = MISSING
    data: DataSchema = field(default_factory=DataSchema)
    out: str = MISSING
    compile: Any = "auto"  # true, false or "auto"


@dataclass
class DMDSchema:
    kind: str = "dmd"
    observables: list[str] = field(default_factory=list)
    constant: bool = True
    ridge: float = 0.0
    scale: bool = True


@dataclass
class FitSchema:
    model: DMDSchema = field(default_factory=DMDSchema)
    data_path: str = MISSING
    out: str | None = None


@dataclass
class DesignCostSchema:
    name: str = MISSING
    weighting: str = "paper"
    Q: Any = "identity"
    R: Any = "identity"
    uncertainty_weight: float = 1.0
    discount: float | None = None


@dataclass
class DesignSchema:
    design: DesignCostSchema = field(default_factory=DesignCostSchema)
    model_path: str = MISSING
    out: str | None = None


@dataclass
class EvalSchema:
    n_seeds: int = 200
    horizon: int = 1000
    seed: int = 10000
    truncation: float | None = None
    x0: str = "zero"
    Q: Any = "identity"
    R: Any = "identity"
    policies: list[str] = field(default_factory=lambda: ["ce_lqr", "full_information"])
    model: str | None = None  # lifted model file -> policy "soc_lqr"
    models: dict[str, str] = field(default_factory=dict)  # more: +eval.models.NAME=PATH
    # if set: redesign every SOC-LQR policy with this weight on tr(QΣ) (sweepable)
    uncertainty_weight: float | None = None
    progress: bool = True


@dataclass
class EvaluateSchema:
    system: Any = MISSING
    eval: EvalSchema = field(default_factory=EvalSchema)
    out_dir: str | None = None
    compile: Any = "auto"


@dataclass
class DeepSchema:
    kind: str = "deep"
    latent_dim: int = 16
    width: int = 64
    depth: int = 2
    activation: str = "elu"
    constant: bool = True
    horizon: int = 30
    discount: float = 0.97
    w_prediction: float = 1.0
    w_latent: float = 0.1
    w_stab: float = 1.0
    stab_margin: float = 0.01
    riccati_iters: int = 30
    lr: float = 3e-3
    weight_decay: float = 0.0
    init_from_dmd: bool = True


@dataclass
class TrainOptions:
    data_path: str | None = None
    seed: int = 0
    batch_size: int = 256
    val_fraction: float = 0.2
    segment: int | None = None
    stride: int = 1
    resume: str | None = None


@dataclass
class LoggerSchema:
    name: str = "tb"


@dataclass
class TrainSchema:
    system: Any = MISSING
    data: DataSchema = field(default_factory=DataSchema)
    model: DeepSchema = field(default_factory=DeepSchema)
    trainer: Any = MISSING  # passed to lightning.Trainer unchanged
    logger: LoggerSchema = field(default_factory=LoggerSchema)
    design: DesignCostSchema = field(default_factory=DesignCostSchema)
    train: TrainOptions = field(default_factory=TrainOptions)


def register() -> None:
    cs = ConfigStore.instance()
    cs.store(name="simulate_schema", node=SimulateSchema)
    cs.store(name="fit_schema", node=FitSchema)
    cs.store(name="design_schema", node=DesignSchema)
    cs.store(name="evaluate_schema", node=EvaluateSchema)
    cs.store(name="train_schema", node=TrainSchema)
