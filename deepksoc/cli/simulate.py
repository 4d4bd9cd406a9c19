"""``python -m deepksoc.simulate``: write a CE-mode dataset under ``data/``
(:func:`deepksoc.pipeline.steps.simulate`).

Example: ``python -m deepksoc.simulate system=paper data=many data.n_traj=2000 data.horizon=100``
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from deepksoc.cli import _entry as entry
from deepksoc.pipeline import steps

# what Ctrl-C leaves, said in one line ({run_dir}: the run's folder)
ON_CTRL_C = ("nothing was written (a dataset is written whole or not at all); the same command"
             " starts again")


@hydra.main(version_base="1.3", config_path=entry.config_path("deepksoc.simulate"),
            config_name="simulate")
@entry.task("deepksoc.simulate", interrupted=ON_CTRL_C)
def hydra_main(cfg: DictConfig) -> None:
    path, ds = steps.simulate(cfg)
    print(ds.summary())
    print(f"wrote {path}")


def main() -> None:
    """The command line (``python -m deepksoc.simulate``, ``deepksoc-simulate``)."""
    entry.run(hydra_main, "simulate")
