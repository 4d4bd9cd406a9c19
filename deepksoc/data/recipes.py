"""A dataset's recipe as data: the data config (``conf/data/*.yaml``) that made a dataset, run
again — with the configured seed, or with fresh seeds from the metadata a dataset records.

Held-out sets, prediction floors and comparisons draw their trajectories through
:func:`regenerate`, so they follow every ``_target_`` of the training data (recipe, input
signal, initial conditions) and every setting of each, instead of restating them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from deepksoc import checks, filters, simulate
from deepksoc.config import instantiate
from deepksoc.errors import DatasetError


def default_path(system_name: str, data_cfg, filt) -> Path:
    """Where a data config's dataset is written when no ``out`` is given (and where
    ``python -m deepksoc.train`` looks for it): ``data/<system>_<data>_N<n>_T<T>_seed<s>.npz``
    for the eKF's data, ``…_seed<s>_<filter>.npz`` for another filter's (its settings, when not
    the configured defaults, are in the metadata, and a step reading the file checks them)."""
    d = data_cfg
    return Path("data") / (f"{system_name}_{d['name']}_N{d['n_traj']}_T{d['horizon']}"
                           f"_seed{d['seed']}{filt.file_suffix}.npz")


def generate(system, data_cfg: DictConfig | dict, *, filter,
             compile: simulate.CompileMode = "auto",
             seed: int | None = None, n_traj: int | None = None, horizon: int | None = None,
             input_scale: float = 1.0) -> simulate.Rollout:
    """Run the recipe of a data config under ``filter`` (a Gaussian :mod:`deepksoc.filters`
    filter, resolved by the caller): its recipe, signals and initial conditions built by
    ``_target_``, drawn from ``torch.Generator().manual_seed(seed)``.

    ``seed``, ``n_traj`` and ``horizon`` default to the config's; ``input_scale`` multiplies
    the input signal (0: the autonomous CE dynamics from the same starts).
    """
    d = OmegaConf.create(data_cfg) if isinstance(data_cfg, dict) else data_cfg
    seed = checks.count("data.seed", d.seed if seed is None else seed)
    signal = instantiate(d.input, "data.input")
    if input_scale != 1.0:
        signal = simulate.ScaledInput(signal, input_scale)
    recipe = instantiate(d.recipe, "data.recipe")
    return recipe(system,
                  n_traj=int(d.n_traj) if n_traj is None else n_traj,
                  horizon=int(d.horizon) if horizon is None else horizon,
                  input_signal=signal,
                  initial_mean=instantiate(d.initial_mean, "data.initial_mean"),
                  initial_cov=instantiate(d.initial_cov, "data.initial_cov"),
                  generator=torch.Generator().manual_seed(seed),
                  filter=filters.require(filter).certainty_equivalent(), compile=compile)


def regenerate(meta: dict[str, Any], system, *, n_traj: int, horizon: int, seed_offset: int = 1,
               input_scale: float = 1.0) -> simulate.Rollout:
    """Fresh trajectories of a dataset's recipe: its recorded data config and filter, seed +
    ``seed_offset``.

    Args:
        meta: a dataset's metadata (``Dataset.meta``); ``meta['data']`` is its data config.
        system: the plant (the dataset's system).
        n_traj, horizon: size of the new set.
        seed_offset: added to the recorded seed (1: the held-out set of the comparisons).
    """
    d = meta.get("data")
    if not isinstance(d, dict) or "recipe" not in d:
        raise DatasetError("dataset metadata records no data recipe (written by an older deepksoc?); "
                           "regenerate the dataset with python -m deepksoc.simulate")
    return generate(system, d, filter=filters.from_record(meta.get("filter")),
                    seed=int(d["seed"]) + seed_offset, n_traj=n_traj, horizon=horizon,
                    input_scale=input_scale)
