"""``python -m deepksoc.fit``: fit a DMD lifted model to a dataset on disk and save it
(:func:`deepksoc.pipeline.steps.fit`)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from deepksoc.cli import _entry as entry
from deepksoc.pipeline import steps

# what Ctrl-C leaves, said in one line ({run_dir}: the run's folder)
ON_CTRL_C = ("no model was written (a model file is written whole or not at all); the same "
             "command starts again")


@hydra.main(version_base="1.3", config_path=entry.config_path("deepksoc.fit"),
            config_name="fit")
@entry.task("deepksoc.fit", interrupted=ON_CTRL_C)
def hydra_main(cfg: DictConfig) -> None:
    out, model = steps.fit(cfg)
    print(f"fitted {model.kind}: lifted dimension {model.lifted_dim}; wrote {out}")


def main() -> None:
    """The command line (``python -m deepksoc.fit``, ``deepksoc-fit``)."""
    entry.run(hydra_main, "fit")
