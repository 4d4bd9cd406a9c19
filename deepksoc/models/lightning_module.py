"""Lightning wiring of the deep Koopman model: losses, logging, optimiser. The maths lives in
:mod:`deepksoc.models.deep` and :mod:`deepksoc.models.losses`; the module is built from
``conf/model/deep.yaml`` by ``_target_`` (the optimiser and scheduler as ``_partial_``)."""

from __future__ import annotations

from collections.abc import Callable

import lightning as L
import torch
from torch import Tensor

from deepksoc.data.windows import TrajectoryBatch
from deepksoc.models import losses, tb_figures
from deepksoc.models.deep import DeepKoopman, activation_name

TERMS = ("total", "prediction", "latent", "stabilisability")


class KoopmanModule(L.LightningModule):
    """Trains a :class:`DeepKoopman`.

    The hyper-parameters are primitives without defaults (``conf/model/deep.yaml`` is their
    home), saved in the checkpoint, so ``KoopmanModule.load_from_checkpoint(path)`` alone
    rebuilds the model (weights_only). ``optimizer`` and ``scheduler`` are partials
    (``optimizer(params)``, ``scheduler(optimizer)``) needed for training only: they are not
    saved as hyper-parameters, and a module loaded for inference has none. ``system`` is the
    plant's ``System.params()`` and ``filter`` the data's filter (``Filter.params()``), recorded
    so that every later step can check them; ``dataset`` the data's file (the design check draws
    its beliefs there).
    """

    def __init__(self, state_dim: int, input_dim: int, *, latent_dim: int, width: int, depth: int,
                 activation: str, constant: bool, horizon: int, discount: float,
                 w_prediction: float, w_latent: float, w_stab: float, stab_margin: float,
                 riccati_iters: int, eta_mean: list[float] | None = None,
                 eta_std: list[float] | None = None, system: dict | None = None,
                 filter: dict | None = None, bilinear: bool = False, dataset: str | None = None,
                 optimizer: Callable | None = None, scheduler: Callable | None = None):
        super().__init__()
        activation = activation_name(activation)  # an Enum from the config: save the plain name
        self.save_hyperparameters(ignore=["optimizer", "scheduler"])
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        self.model = DeepKoopman(state_dim, input_dim, latent_dim=latent_dim, width=width,
                                 depth=depth, activation=activation, constant=constant,
                                 eta_mean=eta_mean, eta_std=eta_std, bilinear=bilinear)
        self.register_buffer("weights", losses.step_weights(horizon, discount), persistent=False)

    def _losses(self, batch):
        # datasets are float64; a run at trainer.precision=32-true trains in float32
        eta, u = (t.to(self.dtype) for t in batch[:2])
        if isinstance(batch, TrajectoryBatch):
            out = losses.trajectory_losses(self.model, eta, u, batch.starts,
                                           self.weights.to(eta))
        else:
            out = losses.rollout_losses(self.model, eta, u, self.weights.to(eta))
        out["stabilisability"] = losses.stabilisability_loss(
            self.model, self.hparams.stab_margin, self.hparams.riccati_iters)
        h = self.hparams
        out["total"] = (h.w_prediction * out["prediction"] + h.w_latent * out["latent"]
                        + h.w_stab * out["stabilisability"])
        return out

    def training_step(self, batch, batch_idx):
        out = self._losses(batch)
        for k in TERMS:
            self.log(f"train/{k}", out[k], on_step=False, on_epoch=True, batch_size=_windows(batch))
        return out["total"]

    def validation_step(self, batch, batch_idx):
        out = self._losses(batch)
        n = _windows(batch)
        for k in TERMS:
            self.log(f"val/{k}", out[k], on_epoch=True, batch_size=n)
        # the checkpoint monitor: unweighted mean multi-step η error over the horizon
        self.log("val/multistep", out["per_step"].mean(), on_epoch=True, prog_bar=True, batch_size=n)

    def on_validation_epoch_end(self):
        # beside the eigenvalue figure, a scalar to follow across epochs and runs: the radius
        # of the learned part (the constant's eigenvalue is 1 by construction, which would hide
        # it: A is block triangular, eig A = eig(A without the constant) ∪ {1})
        with torch.no_grad():
            radius = learned_spectral_radius(self.model)
        self.log("val/spectral_radius_A", radius, batch_size=1)
        tb_figures.log_epoch_figures(self)

    def configure_optimizers(self):
        if self.optimizer_factory is None:
            raise RuntimeError("KoopmanModule was built without an optimizer (a module loaded "
                               "for inference); build it from conf/model/deep.yaml to train")
        opt = self.optimizer_factory(self.parameters())
        if self.scheduler_factory is None:
            return opt
        sched = self.scheduler_factory(opt)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}


def learned_spectral_radius(model) -> Tensor:
    """max |eig| of the lifted A without its constant coordinate (where it has one)."""
    A = model.A.detach()
    c = model.constant_index
    if c is not None:
        keep = [i for i in range(A.shape[0]) if i != c]
        A = A[keep][:, keep]
    return torch.linalg.eigvals(A).abs().max()


def _windows(batch) -> int:
    """How many windows a batch holds (the weight of its losses in the epoch's mean)."""
    if isinstance(batch, TrajectoryBatch):
        return batch.eta.shape[0] * batch.starts.shape[0]
    return batch[0].shape[0]
