"""TensorBoard figures logged each validation epoch: eigenvalues of A, a validation rollout."""

from __future__ import annotations

import numpy as np
import torch

from deepksoc import info_state


def _tb(module):
    logger = module.logger
    exp = getattr(logger, "experiment", None) if logger is not None else None
    return exp if exp is not None and hasattr(exp, "add_figure") else None


def log_epoch_figures(module) -> None:
    tb = _tb(module)
    if tb is None or module.trainer.sanity_checking:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    step = module.current_epoch
    with torch.no_grad():
        eig = torch.linalg.eigvals(module.model.A.detach().cpu()).numpy()
    fig, ax = plt.subplots(figsize=(4, 4))
    t = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(t), np.sin(t), "k-", lw=0.6)
    ax.scatter(eig.real, eig.imag, s=12)
    ax.set_aspect("equal")
    ax.set_title(f"eig(A), epoch {step + 1}")  # 1-based, as the log and the progress bar
    tb.add_figure("eigenvalues/A", fig, global_step=step)
    plt.close(fig)

    dm = getattr(module.trainer, "datamodule", None)
    if dm is None or getattr(dm, "val_eta", None) is None:
        return
    eta, u = (t[:1].to(module.device, module.dtype) for t in (dm.val_eta, dm.val_u))
    H = min(u.shape[1], 100)
    with torch.no_grad():
        pred = module.model.predict(eta[:, 0], u[:, :H])[0].cpu().double()
    n = module.model.state_dim
    true = eta[0, : H + 1].cpu().double()

    def tr(e):
        return torch.diagonal(info_state.decode_unchecked(e)[1], dim1=-2, dim2=-1).sum(-1)

    fig, axes = plt.subplots(2, 1, figsize=(6, 4), sharex=True)
    for i in range(min(n, 3)):
        axes[0].plot(true[:, i], lw=0.8, label=f"x{i + 1} data")
        axes[0].plot(pred[:, i], lw=0.8, ls="--", label=f"x{i + 1} model")
    axes[1].plot(tr(true), lw=0.8, label="tr Σ data")
    axes[1].plot(tr(pred), lw=0.8, ls="--", label="tr Σ model")
    axes[0].legend(fontsize=6, ncol=3)
    axes[1].legend(fontsize=6)
    axes[1].set_xlabel("step")
    tb.add_figure("validation/rollout", fig, global_step=step)
    plt.close(fig)
