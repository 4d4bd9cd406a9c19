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


def register() -> None:
    cs = ConfigStore.instance()
    cs.store(name="simulate_schema", node=SimulateSchema)
