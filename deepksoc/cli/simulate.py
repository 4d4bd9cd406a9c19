"""``python -m deepksoc.simulate``: write a CE-mode dataset under ``data/``.

Example: ``python -m deepksoc.simulate system=paper data=many data.n_traj=2000 data.horizon=100``
"""

from __future__ import annotations

import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from deepksoc import data as datasets
from deepksoc import simulate, systems
from deepksoc.cli import schemas
from deepksoc.config import config_dir, instantiate, require_complete
from deepksoc.errors import ConfigError


def generate(cfg: DictConfig) -> tuple[Path, datasets.Dataset]:
    """Sample (x0, Σ0, u) from the seed, roll the CE filter out, write the dataset atomically."""
    require_complete(cfg, "deepksoc.simulate")
    system = systems.from_config(cfg.system)
    d = cfg.data
    if not isinstance(d.seed, int) or d.seed < 0:
        raise ConfigError(f"data.seed must be a non-negative integer, got {d.seed!r}")
    generator = torch.Generator().manual_seed(int(d.seed))
    mean0, cov0, u = simulate.sample_ce_inputs(
        system, int(d.n_traj), int(d.horizon),
        input_signal=instantiate(d.input, "data.input"),
        initial_mean=instantiate(d.initial_mean, "data.initial_mean"),
        initial_cov=instantiate(d.initial_cov, "data.initial_cov"),
        generator=generator,
    )
    compile_mode = cfg.get("compile", "auto")
    start = time.perf_counter()
    result = simulate.rollout(system, mean0, cov0, u, compile=compile_mode)
    elapsed = time.perf_counter() - start
    meta = {
        "system": system.params(),
        "data": OmegaConf.to_container(d, resolve=True),
        "seed": int(d.seed),
        "mode": "certainty-equivalence",
        "rollout_seconds": round(elapsed, 3),
    }
    path = datasets.save(cfg.out, result.eta, result.u, meta)
    return path, datasets.load(path)


schemas.register()


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="simulate")
def main(cfg: DictConfig) -> None:
    path, ds = generate(cfg)
    print(ds.summary())
    print(f"wrote {path}")
