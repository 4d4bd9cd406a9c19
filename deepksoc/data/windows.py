"""Multi-step training windows over dataset files, split by trajectory.

A window is (η_s, ..., η_{s+H}) with (u_s, ..., u_{s+H-1}) from one trajectory. The
train/validation split is over trajectories (a seeded permutation), so no trajectory
contributes windows to both. A dataset of a few long trajectories (the authors' single
10,000-step run) can first be cut into non-overlapping segments (``segment``), which
are then split like trajectories.
"""

from __future__ import annotations

from typing import NamedTuple

import lightning as L
import torch
from torch import Tensor
from torch.utils.data import DataLoader, Dataset, Sampler

from deepksoc import checks
from deepksoc import data as datasets
from deepksoc.errors import ConfigError
from deepksoc.options import BatchBy


class Windows(Dataset):
    """Windows (η_s..η_{s+H}, u_s..u_{s+H-1}); indexing with a 1-D tensor of window indices
    returns a whole batch in one gather (the DataLoader then runs with ``batch_size=None``)."""

    def __init__(self, eta, u, horizon: int, stride: int = 1):
        self.eta, self.u, self.H = eta, u, horizon
        T = u.shape[1]
        starts = torch.arange(0, T - horizon + 1, stride)
        self.index = torch.cartesian_prod(torch.arange(eta.shape[0]), starts)

    def __len__(self) -> int:
        return self.index.shape[0]

    def __getitem__(self, i):
        if isinstance(i, torch.Tensor):
            t, s = self.index[i].unbind(-1)
            steps = s[:, None] + torch.arange(self.H + 1)
            return self.eta[t[:, None], steps], self.u[t[:, None], steps[:, :-1]]
        t, s = (int(v) for v in self.index[i])
        return self.eta[t, s : s + self.H + 1], self.u[t, s : s + self.H]


class TrajectoryBatch(NamedTuple):
    """Whole trajectories eta (K, T+1, d), u (K, T, m) and the starts (W,) of the windows the
    losses cut from each (``datamodule.batch_by: trajectory``)."""

    eta: Tensor
    u: Tensor
    starts: Tensor


class Trajectories(Dataset):
    """The windows of :class:`Windows` grouped by trajectory: indexing with a 1-D tensor of
    trajectory indices returns a :class:`TrajectoryBatch` of those trajectories, whole."""

    def __init__(self, eta, u, horizon: int, stride: int = 1):
        self.eta, self.u = eta, u
        self.starts = torch.arange(0, u.shape[1] - horizon + 1, stride)

    def __len__(self) -> int:
        return self.eta.shape[0]

    def __getitem__(self, i):
        return TrajectoryBatch(self.eta[i], self.u[i], self.starts)


class BatchIndices(Sampler):
    """Batches of window indices; shuffled with a generator seeded by ``seed + epoch``.

    Lightning calls ``set_epoch`` before every epoch, so the order of epoch k does not
    depend on how many epochs this process has run: a run resumed from ``last.ckpt``
    sees the same batches as one never interrupted, and ends at the same weights.
    """

    def __init__(self, n: int, batch_size: int, shuffle: bool, seed: int = 0):
        self.n, self.batch_size, self.shuffle, self.seed = n, batch_size, shuffle, seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return -(-self.n // self.batch_size)

    def __iter__(self):
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
            order = torch.randperm(self.n, generator=g)
        else:
            order = torch.arange(self.n)
        yield from order.split(self.batch_size)


def _segments(eta, u, length: int):
    N, T, _ = u.shape
    k = T // length
    if k < 1:
        raise ConfigError(f"datamodule.segment={length} is longer than the trajectories ({T} steps)")
    eta_s = torch.stack([eta[:, j * length : j * length + length + 1] for j in range(k)], 1)
    u_s = torch.stack([u[:, j * length : (j + 1) * length] for j in range(k)], 1)
    return eta_s.reshape(N * k, length + 1, -1), u_s.reshape(N * k, length, -1)


class WindowDataModule(L.LightningDataModule):
    """Seeded train/validation windows of H+1 steps from a dataset file.

    Built from ``conf/datamodule/windows.yaml`` (the home of its settings; none has a default
    here): ``horizon`` is the model's H, ``seed`` the run's.
    """

    def __init__(self, path: str, horizon: int, *, batch_size: int, val_fraction: float,
                 seed: int, segment: int | None, stride: int, num_workers: int,
                 batch_by: BatchBy | str):
        super().__init__()
        if horizon < 1:
            raise ConfigError(f"model.horizon must be >= 1, got {horizon}")
        if not 0 < val_fraction < 1:
            raise ConfigError(f"datamodule.val_fraction must be in (0, 1), got {val_fraction}")
        if batch_size < 1 or stride < 1:
            raise ConfigError(f"datamodule.batch_size and datamodule.stride must be >= 1, got "
                              f"{batch_size}, {stride}")
        self.path, self.horizon, self.batch_size = str(path), int(horizon), int(batch_size)
        self.val_fraction, self.seed, self.segment = val_fraction, int(seed), segment
        self.stride, self.num_workers = int(stride), int(num_workers)
        self.batch_by = checks.option(BatchBy, "datamodule.batch_by", batch_by)
        self.train_set = self.val_set = None

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is not None:
            return
        ds = datasets.load(self.path)
        self.meta = ds.meta
        eta, u = ds.eta, ds.u
        if self.segment:
            eta, u = _segments(eta, u, int(self.segment))
        if u.shape[1] < self.horizon:
            raise ConfigError(f"model.horizon={self.horizon} exceeds the trajectory length "
                              f"{u.shape[1]} of {self.path}")
        N = eta.shape[0]
        n_val = max(1, int(round(self.val_fraction * N)))
        if N - n_val < 1:
            raise ConfigError(f"{self.path}: {N} trajectories cannot be split into train and "
                              f"validation; use more trajectories or datamodule.segment")
        perm = torch.randperm(N, generator=torch.Generator().manual_seed(self.seed))
        self.val_traj, self.train_traj = perm[:n_val].sort().values, perm[n_val:].sort().values
        self.train_eta, self.train_u = eta[self.train_traj], u[self.train_traj]
        self.val_eta, self.val_u = eta[self.val_traj], u[self.val_traj]
        self.eta_mean = self.train_eta.reshape(-1, eta.shape[-1]).mean(0)
        self.eta_std = self.train_eta.reshape(-1, eta.shape[-1]).std(0).clamp_min(1e-6)
        self.train_set = Windows(self.train_eta, self.train_u, self.horizon, self.stride)
        self.val_set = Windows(self.val_eta, self.val_u, self.horizon, self.stride)

    def train_dataloader(self):
        if self.batch_by is BatchBy.trajectory:
            # as many whole trajectories as make about batch_size windows
            per_batch = max(1, round(self.batch_size / len(self.train_set.index)
                                     * self.train_eta.shape[0]))
            trajectories = Trajectories(self.train_eta, self.train_u, self.horizon, self.stride)
            return self._loader(trajectories, per_batch, shuffle=True)
        return self._loader(self.train_set, self.batch_size, shuffle=True)

    def val_dataloader(self):
        return self._loader(self.val_set, max(self.batch_size, 1024), shuffle=False)

    def _loader(self, items: Dataset, batch_size: int, shuffle: bool) -> DataLoader:
        sampler = BatchIndices(len(items), batch_size, shuffle, seed=self.seed + 1)
        return DataLoader(items, sampler=sampler, batch_size=None, num_workers=self.num_workers)
