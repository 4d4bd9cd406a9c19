import torch

from deepksoc import data
from deepksoc.data.windows import BatchIndices, Windows


def _dataset(tmp_path, paper, n_traj=10, T=12):
    from deepksoc import simulate

    g = torch.Generator().manual_seed(0)
    mean0, cov0, u = simulate.sample_ce_inputs(
        paper, n_traj, T, input_signal=simulate.GaussianInput(std=0.5, mean=0.0),
        initial_mean=simulate.GaussianMean(std=2.0, mean=0.0),
        initial_cov=simulate.DiagUniformCov(low=0.1, high=1.0),
        generator=g)
    r = simulate.rollout(paper, mean0, cov0, u, compile=False)
    return data.save(tmp_path / "d.npz", r.eta, r.u, {"seed": 0})


def _windows(path, **settings):
    """The DataModule of conf/datamodule/windows.yaml, ``settings`` overriding."""
    from deepksoc import config

    return config.build("datamodule/windows", path=str(path), **{"seed": 0, **settings})


def test_split_is_by_trajectory_and_seeded(tmp_path, paper):
    path = _dataset(tmp_path, paper)
    a = _windows(path, horizon=4, val_fraction=0.3, seed=3)
    b = _windows(path, horizon=4, val_fraction=0.3, seed=3)
    c = _windows(path, horizon=4, val_fraction=0.3, seed=4)
    for dm in (a, b, c):
        dm.setup("fit")
    assert set(a.train_traj.tolist()).isdisjoint(a.val_traj.tolist())
    assert sorted(a.train_traj.tolist() + a.val_traj.tolist()) == list(range(10))
    assert torch.equal(a.val_traj, b.val_traj) and not torch.equal(a.val_traj, c.val_traj)
    ds = data.load(path)
    # every validation window comes from a held-out trajectory, none from a training one
    val_eta = torch.cat([eta for eta, _ in a.val_dataloader()])
    for w in val_eta[:, 0]:
        hits = (ds.eta == w).all(-1).any(-1).nonzero().flatten().tolist()
        assert set(hits) <= set(a.val_traj.tolist())


def test_trajectory_batches_hold_every_training_trajectory_once_per_epoch(tmp_path, paper):
    """datamodule.batch_by=trajectory: whole training trajectories, about batch_size windows a
    batch, each trajectory once per epoch in the seeded order of that epoch; validation stays
    by window."""
    from deepksoc.data.windows import TrajectoryBatch

    path = _dataset(tmp_path, paper)
    dm = _windows(path, horizon=4, val_fraction=0.3, batch_by="trajectory", batch_size=14,
                  stride=2)
    dm.setup("fit")
    loader = dm.train_dataloader()
    per_trajectory = len(dm.train_set.index) // dm.train_eta.shape[0]
    orders = []
    for epoch in (0, 1, 0):
        loader.sampler.set_epoch(epoch)
        batches = list(loader)
        assert all(isinstance(b, TrajectoryBatch) for b in batches)
        assert batches[0].eta.shape[0] == round(14 / per_trajectory)
        assert torch.equal(batches[0].starts, dm.train_set.index[:per_trajectory, 1])
        seen = torch.cat([b.eta[:, 0] for b in batches])
        rows = [int((dm.train_eta[:, 0] == r).all(-1).nonzero()) for r in seen]
        assert sorted(rows) == list(range(dm.train_eta.shape[0]))
        orders.append(rows)
    assert orders[0] == orders[2] != orders[1]
    assert not isinstance(next(iter(dm.val_dataloader())), TrajectoryBatch)


def test_batch_gather_equals_item_by_item(tmp_path, paper):
    ds = data.load(_dataset(tmp_path, paper))
    w = Windows(ds.eta, ds.u, horizon=5, stride=2)
    idx = torch.tensor([0, 3, 7, len(w) - 1])
    eta, u = w[idx]
    for j, i in enumerate(idx.tolist()):
        e_i, u_i = w[i]
        assert torch.equal(eta[j], e_i) and torch.equal(u[j], u_i)
    assert eta.shape == (4, 6, 9) and u.shape == (4, 5, 1)


def test_epoch_order_depends_only_on_seed_and_epoch():
    a, b = BatchIndices(50, 8, shuffle=True, seed=1), BatchIndices(50, 8, shuffle=True, seed=1)
    a.set_epoch(3)
    list(b)  # a process that already ran other epochs ...
    b.set_epoch(3)  # ... sees the same order for epoch 3
    assert [x.tolist() for x in a] == [x.tolist() for x in b]
    b.set_epoch(4)
    assert [x.tolist() for x in a] != [x.tolist() for x in b]
    assert sorted(torch.cat(list(a)).tolist()) == list(range(50)) and len(a) == 7
