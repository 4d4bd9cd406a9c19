"""``python -m deepksoc.simulate``: write a CE-mode dataset under ``data/``.

Example: ``python -m deepksoc.simulate system=paper data=many data.n_traj=2000 data.horizon=100``
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig

from deepksoc import data as datasets
from deepksoc import filters, schemas, systems
from deepksoc.cli import _entry as entry
from deepksoc.config import compile_kwargs, config_dir, container, require_complete

log = logging.getLogger("deepksoc.simulate")


def generate(cfg: DictConfig) -> tuple[Path, datasets.Dataset]:
    """Run the data config's recipe from its seed and write the dataset atomically; its
    metadata records the system, the filter and the whole data config (recipe, signals, seed)."""
    require_complete(cfg, "deepksoc.simulate")
    system = systems.from_config(cfg.system)
    filt = filters.resolve(cfg.filter, system)
    d = cfg.data
    log.info("simulate: system %s, %s, data=%s (recipe %s), %d trajectories x %d steps, seed %d",
             system.name, filters.describe(filt), d.name, d.recipe._target_.rsplit(".", 1)[-1],
             d.n_traj, d.horizon, d.seed)
    start = time.perf_counter()
    result = datasets.generate(system, cfg.data, filter=filt, **compile_kwargs(cfg))
    elapsed = time.perf_counter() - start
    log.info("CE rollouts done in %.2f s", elapsed)
    meta = {
        "system": system.params(),
        "filter": filt.params(),
        "data": container(cfg.data),
        "seed": int(cfg.data.seed),
        "mode": "certainty-equivalence",
        "rollout_seconds": round(elapsed, 3),
    }
    out = cfg.out or datasets.default_path(system.name, cfg.data, filt)
    path = datasets.save(out, result.eta, result.u, meta)
    log.info("wrote %s (%.1f MB)", path, path.stat().st_size / 1e6)
    return path, datasets.load(path)


schemas.register()


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="simulate")
@entry.task("deepksoc.simulate")
def hydra_main(cfg: DictConfig) -> None:
    path, ds = generate(cfg)
    print(ds.summary())
    print(f"wrote {path}")


def main() -> None:
    """The command line (``python -m deepksoc.simulate``, ``deepksoc-simulate``)."""
    entry.run(hydra_main)
