"""``python -m deepksoc.search``: direct policy search, the best-in-class belief feedback
(:func:`deepksoc.pipeline.training.search`).

Builds the plant (``system/``), the filter (``filter/``), the cost (``cost/``), the policy module
(``search_policy/``: affine or MLP, started at the CE-LQR gain), the trainer, logger and callbacks
from their groups, and trains by backpropagation through the closed loop (:mod:`deepksoc.search`).
The run folder (Hydra's) holds its config (.hydra/), checkpoints/ (best.ckpt: the lowest
validation realised cost; last.ckpt) and the TensorBoard logs (tb/). ``policies.load(best.ckpt)``
and ``python -m deepksoc.evaluate +eval.models.search=<best.ckpt>`` run it on held-out seeds.
"""

from __future__ import annotations

import hydra
import torch
from omegaconf import DictConfig

from deepksoc.cli import _entry as entry
from deepksoc.pipeline import training

# what Ctrl-C leaves, said in one line ({run_dir}: the run's folder)
ON_CTRL_C = ("the checkpoints of the epochs it finished are kept in {run_dir}/checkpoints: the"
             " same command with hydra.run.dir={run_dir} resumes from its last.ckpt")


@hydra.main(version_base="1.3", config_path=entry.config_path("deepksoc.search"),
            config_name="search")
@entry.task("deepksoc.search", interrupted=ON_CTRL_C)
def hydra_main(cfg: DictConfig) -> float:
    torch.set_default_dtype(torch.float64)
    out = training.search(cfg, entry.run_dir())
    start = "" if out["start_cost"] is None else f" (start policy {out['start_cost']:.4g})"
    print(f"best checkpoint {out['best']}: validation realised cost {out['best_cost']:.4g}"
          f"{start}; {out['seconds']} s")
    return out["best_cost"]  # the value an Optuna sweeper minimises


def main() -> None:
    """The command line (``python -m deepksoc.search``, ``deepksoc-search``)."""
    entry.run(hydra_main, "search")
