"""``python -m deepksoc.simulate``: write a CE-mode dataset under ``data/``.

Example: ``python -m deepksoc.simulate system=paper data=many data.n_traj=2000 data.horizon=100``
"""

from __future__ import annotations

import time
from pathlib import Path

import hydra
from omegaconf import DictConfig

from deepksoc import data as datasets
from deepksoc import schemas, systems
from deepksoc.config import compile_kwargs, config_dir, container, require_complete


def generate(cfg: DictConfig) -> tuple[Path, datasets.Dataset]:
    """Run the data config's recipe from its seed and write the dataset atomically; its
    metadata records the system and the whole data config (recipe, signals, seed)."""
    require_complete(cfg, "deepksoc.simulate")
    system = systems.from_config(cfg.system)
    start = time.perf_counter()
    result = datasets.generate(system, cfg.data, **compile_kwargs(cfg))
    elapsed = time.perf_counter() - start
    meta = {
        "system": system.params(),
        "data": container(cfg.data),
        "seed": int(cfg.data.seed),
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
