"""The controller of the encoder being trained, judged as the evaluation judges controllers.

Prediction error is not what the design needs (docs/deep-koopman.md: an encoder that predicts η
four times better than DMD controlled 2% better). :class:`ClosedLoopValidation` reads out the
configured design from the current encoder every ``every_n_epochs`` epochs and runs its
controller against the real plant with the real filter (not the CE dynamics it was trained on)
on fixed validation seeds, apart from the evaluation's. It logs, beside the losses:

* ``val/realised_cost``: the mean realised cost over the validation seeds, a seed that diverged
  (or every seed, where the design itself fails) counted at ``diverged_cost``, so the number a
  checkpoint or early stopping monitors is always finite and a diverging controller reads as
  dear, never as NaN;
* ``val/diverged``: the fraction of seeds that diverged (1 where the design failed);
* ``val/design_gap``: the design check's gap (its CE rollout against what the lifted model
  predicts; docs/scheduling.md), +inf where the design failed.

Between measurements the last values are logged again: a checkpoint chosen on
``val/realised_cost`` is one of an epoch it was measured at (``ModelCheckpoint`` keeps a
checkpoint only when the value improves), and early stopping's patience counts validation
epochs. ``callbacks.model_checkpoint.monitor=val/realised_cost`` selects the best checkpoint on
it; ``+callbacks.early_stopping={_target_: lightning.pytorch.callbacks.EarlyStopping, monitor:
val/realised_cost, patience: 5}`` stops on it.
"""

from __future__ import annotations

import copy
import logging
import math
import warnings

import numpy as np
import torch
from lightning.pytorch.callbacks import Callback

from deepksoc import checks, config, evaluation, policies
from deepksoc.errors import ConfigError, DesignError
from deepksoc.options import InitialState
from deepksoc.pipeline import steps

log = logging.getLogger("deepksoc.train")

METRICS = ("realised_cost", "diverged", "design_gap")


class ClosedLoopValidation(Callback):
    """Every ``every_n_epochs`` epochs (0: never), the design of the current encoder run on
    ``n_seeds`` validation seeds from ``seed`` for ``horizon`` steps with the real filter.

    Args:
        x0: the true initial state, as ``eval.x0`` (``zero`` or ``prior``).
        divergence_bound: as ``eval.divergence_bound`` (None: the evaluation's).
        diverged_cost: the realised cost a diverged seed counts at in ``val/realised_cost``.
    """

    def __init__(self, every_n_epochs: int, n_seeds: int, horizon: int, seed: int, x0: str,
                 divergence_bound: float | None, diverged_cost: float):
        key = "callbacks.closed_loop."
        self.every = checks.count(key + "every_n_epochs", every_n_epochs)
        self.n_seeds = checks.positive_int(key + "n_seeds", n_seeds)
        self.horizon = checks.positive_int(key + "horizon", horizon)
        self.seed = checks.count(key + "seed", seed)
        self.x0 = checks.option(InitialState, key + "x0", x0).value
        if divergence_bound is None:  # the evaluation's, whose setting has its home there
            divergence_bound = config.load_option("eval", "default").divergence_bound
        self.divergence_bound = checks.finite_number(key + "divergence_bound", divergence_bound,
                                                     minimum=0, strict=True)
        self.diverged_cost = checks.finite_number(key + "diverged_cost", diverged_cost,
                                                  minimum=0, strict=True)
        self.context: dict | None = None
        self.last: dict[str, float] | None = None
        self.measured: dict[int, dict[str, float]] = {}  # by epoch (from 0), this process's

    def bind(self, *, system, filter, cost, options: dict, node: dict, dataset: str) -> None:
        """What the design and the closed loop need, given by the training step: the system,
        the real filter (not the CE one the data were made with), the cost, the design's
        options and node, the dataset (the design check's beliefs)."""
        self.context = {"system": system, "filter": filter, "cost": cost, "options": options,
                        "node": node, "dataset": dataset}

    def setup(self, trainer, pl_module, stage: str) -> None:
        if self.context is None:
            raise ConfigError("callbacks.closed_loop: the closed-loop validation judges the "
                              "controller of a deep Koopman model; only python -m "
                              "deepksoc.train gives it the system, filter, cost and design")

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking or self.every == 0:
            return
        if self.last is None or trainer.current_epoch % self.every == 0:
            # the design is in float64, the closed loop on the CPU (wherever the training runs)
            model = copy.deepcopy(pl_module.model).cpu().double().eval()
            model.meta = {"system": pl_module.hparams.system,
                          "filter": pl_module.hparams.filter, "dataset": self.context["dataset"]}
            self.last = self.measured[trainer.current_epoch] = self.measure(model)
            log.info("epoch %d: the design of this encoder realises %.4g on %d validation seeds "
                     "(diverged %.0f%%, design gap %.3g)", trainer.current_epoch + 1,
                     self.last["realised_cost"], self.n_seeds, 100 * self.last["diverged"],
                     self.last["design_gap"])
        for name in METRICS:
            pl_module.log(f"val/{name}", self.last[name], prog_bar=name == "realised_cost",
                          batch_size=1)

    def of_epoch(self, epoch: int | None, model) -> dict[str, float]:
        """The metrics of the checkpoint of ``epoch`` (``model``, read from it): those measured
        at that epoch where this run measured it (the same weights: the closed loop of a long
        horizon is the end's dearest step to repeat), else measured now."""
        if epoch in self.measured:
            return self.measured[epoch]
        return self.measure(model)

    @torch.no_grad()
    def measure(self, model) -> dict[str, float]:
        """The three metrics of ``model``'s design (a failed design: every seed diverged)."""
        c = self.context
        failed = {"realised_cost": self.diverged_cost, "diverged": 1.0, "design_gap": math.inf}
        try:
            result = policies.readouts.design(model, c["cost"], c["options"])
        except DesignError as exc:
            log.info("the design of this encoder failed (%s): every validation seed counted "
                     "as diverged", exc)
            return failed
        with warnings.catch_warnings():  # a flagged gap is this metric's to report, not a warning
            warnings.simplefilter("ignore")
            gap = steps.checked_design(model, c["system"], c["cost"], c["options"], result,
                                       {**c["node"], "strict": False}, "the current encoder",
                                       dataset=c["dataset"])["gap"]
        policy = policies.readouts.policy(model, result, c["cost"], c["options"])
        ev = evaluation.evaluate(
            c["system"], {"val": policy}, n_seeds=self.n_seeds, horizon=self.horizon,
            seed=self.seed, cost=c["cost"], truncation=None, x0=self.x0, filter=c["filter"],
            allow_filter_mismatch=False, posterior="none", particles=0,
            divergence_bound=self.divergence_bound, compile=False, trace_seeds=0)
        cost = ev.column("val", "realised_cost")
        finite = np.isfinite(cost)
        return {"realised_cost": float(np.where(finite, cost, self.diverged_cost).mean()),
                "diverged": float(1 - finite.mean()), "design_gap": float(gap)}
