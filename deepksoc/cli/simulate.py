"""``python -m deepksoc.simulate``: write a CE-mode dataset under ``data/``
(:func:`deepksoc.pipeline.steps.simulate`).

Example: ``python -m deepksoc.simulate system=paper data=many data.n_traj=2000 data.horizon=100``
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from deepksoc.cli import _entry as entry
from deepksoc.config import config_dir
from deepksoc.pipeline import steps


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="simulate")
@entry.task("deepksoc.simulate")
def hydra_main(cfg: DictConfig) -> None:
    path, ds = steps.simulate(cfg)
    print(ds.summary())
    print(f"wrote {path}")


def main() -> None:
    """The command line (``python -m deepksoc.simulate``, ``deepksoc-simulate``)."""
    entry.run(hydra_main, "simulate")
