"""``python -m deepksoc.train``: train the deep Koopman model, checkpoint it, design K_Ψ on the best
(:func:`deepksoc.pipeline.training.train`).

Every component is built from its config group by ``_target_``: the model (``model/``, with its
optimiser and scheduler as partials), the windows (``datamodule/``), the trainer
(``trainer/``), the logger (``logger/``) and the callbacks (``callbacks/``). Each run's folder
(Hydra's) holds its config (.hydra/), checkpoints/ (best.ckpt, last.ckpt), the TensorBoard logs
(tb/), and best.gain.pt beside best.ckpt.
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


@hydra.main(version_base="1.3", config_path=entry.config_path("deepksoc.train"),
            config_name="train")
@entry.task("deepksoc.train", interrupted=ON_CTRL_C)
def hydra_main(cfg: DictConfig) -> float:
    torch.set_default_dtype(torch.float64)
    objective = training.objective(cfg)
    out = training.train(cfg, entry.run_dir())
    failed = out["metrics"].get("design_failed")
    gain = f"gain {out['gain']}" if failed is None else f"no gain: its design failed ({failed})"
    print(f"best checkpoint {out['best']} (val/multistep {out['metrics']['val_multistep']:.4g}); "
          f"{gain}; {out['metrics']['train_seconds']} s")
    return out["metrics"][objective]  # the value an Optuna sweeper minimises


def main() -> None:
    """The command line (``python -m deepksoc.train``, ``deepksoc-train``)."""
    entry.run(hydra_main, "train")
