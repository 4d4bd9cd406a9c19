"""``python -m deepksoc.fit``: fit a DMD lifted model to a dataset on disk and save it
(:func:`deepksoc.pipeline.steps.fit`)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from deepksoc.cli import _entry as entry
from deepksoc.config import config_dir
from deepksoc.pipeline import steps


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="fit")
@entry.task("deepksoc.fit")
def hydra_main(cfg: DictConfig) -> None:
    out, model = steps.fit(cfg)
    print(f"fitted {model.kind}: lifted dimension {model.lifted_dim}; wrote {out}")


def main() -> None:
    """The command line (``python -m deepksoc.fit``, ``deepksoc-fit``)."""
    entry.run(hydra_main, "fit")
