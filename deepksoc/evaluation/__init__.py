"""Closed-loop Monte Carlo evaluation of policies against the real plant and the real filter.

:func:`evaluate` (:mod:`.monte_carlo`) runs every policy on the same seeds with the same noise;
:mod:`.metrics` defines the per-seed metrics (realised cost on the true state, the wide-sense
cost, the design's own objective, estimation error, ...); :mod:`.intervals` the 95% intervals
(order statistics for a median, BCa for a mean); :mod:`.report` gives the medians with them,
paired per-seed comparisons, results.csv, summary.md, Fig. 3/4 (when asked), and the
evaluations saved and read back; :mod:`.tuning` chooses the design's uncertainty weight.

``python -m deepksoc.evaluate`` (Hydra, :mod:`deepksoc.cli.evaluate`) writes them into its run folder.
"""

from deepksoc.evaluation.intervals import MEDIAN_INTERVAL, bca_mean, median_interval, percentile_mean
from deepksoc.evaluation.metrics import METRICS, design_objective, run_metrics
from deepksoc.evaluation.monte_carlo import Evaluation, evaluate, posterior_particles, run_settings
from deepksoc.evaluation.report import (
    COLUMNS,
    EVALUATION_FILE,
    chi2_band,
    comparison_table,
    consistency_table,
    console_table,
    draw_figures,
    figure3,
    figure4,
    labelled_table,
    load_evaluation,
    paired,
    paired_text,
    result_figures,
    save_evaluation,
    summary_table,
    write_results,
)
from deepksoc.evaluation.tuning import tune, tune_weight, tuned_soc_lqr

__all__ = ["evaluate", "Evaluation", "run_settings", "posterior_particles", "run_metrics", "design_objective",
           "METRICS", "COLUMNS", "EVALUATION_FILE", "MEDIAN_INTERVAL", "bca_mean", "median_interval",
           "percentile_mean",
           "chi2_band",
           "comparison_table", "consistency_table", "labelled_table", "paired", "paired_text",
           "summary_table", "console_table", "write_results", "save_evaluation",
           "load_evaluation", "tune", "tune_weight", "tuned_soc_lqr", "draw_figures",
           "result_figures", "figure3", "figure4"]
