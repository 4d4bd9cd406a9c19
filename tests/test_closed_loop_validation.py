"""The closed-loop validation of training (deepksoc/pipeline/validation.py): it logs the
controller of the current encoder, checkpoints and early stopping monitor it, and a design that
fails or a closed loop that diverges reads as diverged and dear, never as NaN."""

import math

import pytest
import torch
from artefacts import TINY_TRAIN, TRAIN
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from deepksoc import costs, filters, models, systems
from deepksoc.config import container
from deepksoc.design import readouts
from deepksoc.pipeline import compose, training
from deepksoc.pipeline.validation import METRICS, ClosedLoopValidation


def _train(artefacts, folder, *overrides):
    return training.train(compose("train", [f"train.data_path={artefacts.dataset}", *TINY_TRAIN,
                                            *overrides]), folder)


def _scalars(out, tag):
    acc = EventAccumulator(str(out["tb_dir"]), size_guidance={"scalars": 0})
    acc.Reload()
    return [e.value for e in acc.Scalars(tag)]


@pytest.mark.slow  # two training runs
def test_it_logs_the_current_controller_each_epoch_and_carries_it_between_measurements(
        artefacts, tmp_path):
    """Measured at every epoch: three values of each metric, finite, and a checkpoint chosen on
    val/realised_cost is the epoch of the least value; measured every second epoch: the value
    of epoch 1 carried to epoch 2, a new one at epoch 3."""
    out = _train(artefacts, tmp_path / "every", "trainer.max_epochs=3",
                 "callbacks.model_checkpoint.monitor=val/realised_cost")
    for name in METRICS:
        values = _scalars(out, f"val/{name}")
        assert len(values) == 3 and all(math.isfinite(v) for v in values), (name, values)
    realised = _scalars(out, "val/realised_cost")
    best = torch.load(out["best"], weights_only=True)
    assert best["epoch"] == realised.index(min(realised))
    # the run's val_multistep is the chosen checkpoint's, not the monitored value
    assert out["metrics"]["val_multistep"] == pytest.approx(  # TensorBoard keeps float32
        _scalars(out, "val/multistep")[best["epoch"]], rel=1e-6)
    sparse = _train(artefacts, tmp_path / "sparse", "trainer.max_epochs=3",
                    "callbacks.closed_loop.every_n_epochs=2")
    carried = _scalars(sparse, "val/realised_cost")
    assert carried[0] == carried[1] == realised[0] and carried[2] == realised[2]


@pytest.mark.slow  # a training run
def test_early_stopping_on_the_realised_cost_stops_the_run(artefacts, tmp_path, monkeypatch):
    """An improvement of 1e9 required: the second measurement is none, and the run of five
    epochs stops after its second. The best checkpoint's metrics are its epoch's measurement,
    not a third closed loop, and equal a fresh one of that checkpoint."""
    closed_loops = []
    measure = ClosedLoopValidation.measure
    monkeypatch.setattr(ClosedLoopValidation, "measure",
                        lambda self, model: closed_loops.append(1) or measure(self, model))
    out = _train(artefacts, tmp_path, "trainer.max_epochs=5",
                 "+callbacks.early_stopping={_target_: lightning.pytorch.callbacks.EarlyStopping,"
                 " monitor: val/realised_cost, patience: 0, min_delta: 1.0e9, mode: min}")
    assert out["metrics"]["epochs"] == 2
    assert len(_scalars(out, "val/realised_cost")) == 2 and len(closed_loops) == 2
    # the best checkpoint's controller on the same seeds: what train.objective=val_realised_cost
    # returns to a sweeper
    best = torch.load(out["best"], weights_only=True)["epoch"]
    assert out["metrics"]["val_realised_cost"] == pytest.approx(  # TensorBoard keeps float32
        _scalars(out, "val/realised_cost")[best], rel=1e-6)
    fresh = _validation(artefacts, n_seeds=TRAIN["callbacks.closed_loop.n_seeds"],
                        horizon=TRAIN["callbacks.closed_loop.horizon"])  # the run's seeds
    judged = fresh.of_epoch(best, models.load_model(out["best"]))  # nothing measured: a loop
    assert len(closed_loops) == 3
    assert (judged["realised_cost"], judged["diverged"]) == (
        out["metrics"]["val_realised_cost"], out["metrics"]["val_diverged"])


def _validation(artefacts, **settings):
    node = compose("train", ["callbacks.closed_loop.n_seeds=3",
                             "callbacks.closed_loop.horizon=30"]).callbacks.closed_loop
    callback = ClosedLoopValidation(**{**{k: v for k, v in container(node).items()
                                          if k != "_target_"}, **settings})
    cfg = compose("train")
    system = systems.build("paper")
    callback.bind(system=system, filter=filters.build("ekf", system), cost=costs.build(cfg.cost),
                  options=readouts.record(container(cfg.design)), node=container(cfg.design),
                  dataset=str(artefacts.dataset))
    return callback


def test_a_failed_design_and_a_diverged_loop_read_as_diverged_and_dear_not_nan(artefacts):
    model = models.load_model(artefacts.deep["best"])
    ok = _validation(artefacts).measure(model)
    assert ok["diverged"] == 0.0 and math.isfinite(ok["realised_cost"])
    # every seed past a bound of 1e-9 at its first step: diverged, counted at diverged_cost
    lost = _validation(artefacts, divergence_bound=1e-9, diverged_cost=123.0).measure(model)
    assert lost["diverged"] == 1.0 and lost["realised_cost"] == 123.0
    # an unstable mode no input reaches: the design is refused, every seed counted as diverged
    with torch.no_grad():
        model.A_z.copy_(2.0 * torch.eye(model.A_z.shape[0], dtype=model.A_z.dtype))
        model.B_z.zero_()
    failed = _validation(artefacts, diverged_cost=456.0).measure(model)
    assert failed == {"realised_cost": 456.0, "diverged": 1.0, "design_gap": math.inf}


def test_the_documented_commands_compose_a_checkpoint_and_early_stopping_on_it():
    """docs/deep-koopman.md's commands: with callbacks=closed_loop_best or by hand, the
    checkpoint monitors val/realised_cost and the early stopping callback builds on it too."""
    from lightning.pytorch.callbacks import EarlyStopping

    from deepksoc.config import instantiate

    for overrides in (["callbacks=closed_loop_best", "trainer.max_epochs=70"],
                      ["callbacks.model_checkpoint.monitor=val/realised_cost",
                       "+callbacks.early_stopping={_target_: lightning.pytorch.callbacks."
                       "EarlyStopping, monitor: val/realised_cost, patience: 5, mode: min}"]):
        cfg = compose("train", overrides)
        assert cfg.callbacks.model_checkpoint.monitor == "val/realised_cost"
        stop = instantiate(cfg.callbacks.early_stopping, "callbacks.early_stopping")
        assert isinstance(stop, EarlyStopping) and stop.monitor == "val/realised_cost"
        assert cfg.callbacks.closed_loop.every_n_epochs >= 1
    # and the experiment's own choice (the measurement in docs/deep-koopman.md)
    chosen = compose("train", ["experiment=paper_deep"])
    assert chosen.callbacks.model_checkpoint.monitor == "val/realised_cost"
    assert chosen.train.objective == "val_realised_cost"
    assert chosen.callbacks.early_stopping.monitor == "val/realised_cost"


@pytest.mark.slow  # a training run and its cached rerun
def test_a_training_whose_design_fails_is_kept_with_no_gain_and_reused(artefacts, tmp_path,
                                                                       monkeypatch):
    """The training is done when its best checkpoint's design fails: the run is finished and
    cached, its metrics say why, no gain file is written; a rerun reuses it (the benchmark then
    reports the controller as failed)."""
    from deepksoc.errors import UnstabilisableError

    def refuse(*args, **kwargs):
        raise UnstabilisableError("(A, B) is not stabilisable (injected)")

    monkeypatch.setattr("deepksoc.policies.readouts.design", refuse)
    out = _train(artefacts, tmp_path, "trainer.max_epochs=1")
    assert out["gain"] is None and not models.gain_path_for(out["best"]).exists()
    assert out["metrics"]["design_failed"].startswith("UnstabilisableError: (A, B) is not")
    assert out["metrics"]["val_realised_cost"] == 1e4 and out["metrics"]["val_diverged"] == 1.0
    again = _train(artefacts, tmp_path, "trainer.max_epochs=1")
    assert again["gain"] is None and again["best"] == out["best"]
    assert again["metrics"]["design_failed"] == out["metrics"]["design_failed"]
    assert again["metrics"]["train_seconds"] == out["metrics"]["train_seconds"]  # not retrained
