"""``python -m deepksoc.evaluate``: closed-loop Monte Carlo of CE-LQR, SOC-LQR(s) and yardsticks
(:func:`deepksoc.pipeline.steps.evaluate`)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from deepksoc import evaluation
from deepksoc.cli import _entry as entry
from deepksoc.pipeline import steps

# what Ctrl-C leaves, said in one line ({run_dir}: the run's folder)
ON_CTRL_C = ("no results were written (results.csv is written last, whole); the same command "
             "starts again")


@hydra.main(version_base="1.3", config_path=entry.config_path("deepksoc.evaluate"),
            config_name="evaluate")
@entry.task("deepksoc.evaluate", interrupted=ON_CTRL_C)
def hydra_main(cfg: DictConfig) -> float:
    ev, paths = steps.evaluate(cfg, cfg.out_dir or entry.run_dir())
    print(evaluation.console_table(ev))
    print(f"(median [95% CI] over seeds; every metric: {paths['summary']})")
    print("\n" + evaluation.consistency_table(ev))
    print("\n" + "\n".join(f"{k}: {v}" for k, v in paths.items()))
    # for sweepers: the median realised cost of the last policy listed
    return float(evaluation.median_interval(ev.column(ev.policies[-1], "realised_cost"))[0])


def main() -> None:
    """The command line (``python -m deepksoc.evaluate``, ``deepksoc-evaluate``)."""
    entry.run(hydra_main, "evaluate")
