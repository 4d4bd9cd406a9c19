"""Lightning wiring of the deep Koopman model: losses, logging, optimiser. The maths lives in
:mod:`deepksoc.models.deep` and :mod:`deepksoc.models.losses`."""

from __future__ import annotations

import lightning as L
import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from deepksoc._atomic import atomic_write
from deepksoc.models import losses
from deepksoc.models.deep import DeepKoopman


class KoopmanModule(L.LightningModule):
    """Trains a :class:`DeepKoopman`. Hyper-parameters are primitives only, so
    ``KoopmanModule.load_from_checkpoint(path)`` alone rebuilds the model (weights_only)."""

    def __init__(self, state_dim: int, input_dim: int, latent_dim: int = 16, width: int = 64,
                 depth: int = 2, activation: str = "elu", constant: bool = True,
                 eta_mean: list[float] | None = None, eta_std: list[float] | None = None,
                 horizon: int = 30, discount: float = 0.97, w_prediction: float = 1.0,
                 w_latent: float = 0.1, w_stab: float = 1.0, stab_margin: float = 0.01,
                 riccati_iters: int = 30, lr: float = 1e-3, weight_decay: float = 0.0):
        super().__init__()
        self.save_hyperparameters()
        self.model = DeepKoopman(state_dim, input_dim, latent_dim, width, depth, activation,
                                 constant, eta_mean, eta_std)
        self.register_buffer("weights", losses.step_weights(horizon, discount), persistent=False)

    def _losses(self, batch):
        # datasets are float64; a run at trainer.precision=32-true trains in float32
        eta, u = (t.to(self.dtype) for t in batch)
        out = losses.rollout_losses(self.model, eta, u, self.weights.to(eta))
        out["stabilisability"] = losses.stabilisability_loss(
            self.model, self.hparams.stab_margin, self.hparams.riccati_iters)
        h = self.hparams
        out["total"] = (h.w_prediction * out["prediction"] + h.w_latent * out["latent"]
                        + h.w_stab * out["stabilisability"])
        return out

    def training_step(self, batch, batch_idx):
        out = self._losses(batch)
        for k in ("total", "prediction", "latent", "stabilisability"):
            self.log(f"train/{k}", out[k], on_step=False, on_epoch=True, batch_size=batch[0].shape[0])
        return out["total"]

    def validation_step(self, batch, batch_idx):
        out = self._losses(batch)
        n = batch[0].shape[0]
        for k in ("total", "prediction", "latent", "stabilisability"):
            self.log(f"val/{k}", out[k], on_epoch=True, batch_size=n)
        # the checkpoint monitor: unweighted mean multi-step η error over the horizon
        self.log("val/multistep", out["per_step"].mean(), on_epoch=True, prog_bar=True, batch_size=n)

    def on_validation_epoch_end(self):
        from deepksoc.models import tb_figures

        tb_figures.log_epoch_figures(self)

    def configure_optimizers(self):
        opt = torch.optim.Adam(self.parameters(), lr=self.hparams.lr,
                               weight_decay=self.hparams.weight_decay)
        max_epochs = max(1, int(self.trainer.max_epochs or 1)) if self.trainer else 1
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max_epochs)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}


class AtomicCheckpointIO(TorchCheckpointIO):
    """Checkpoints written through :func:`deepksoc._atomic.atomic_write` (temporary file,
    fsync, rename): a run killed while saving leaves the previous ``last.ckpt`` intact,
    never a truncated one that ``--resume`` would choke on."""

    def save_checkpoint(self, checkpoint, path, storage_options=None) -> None:
        if storage_options is not None:
            raise TypeError("AtomicCheckpointIO takes no storage_options")
        atomic_write(path, lambda fh: torch.save(checkpoint, fh))
