import json
import os
import signal
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch

from deepksoc import data, simulate, systems
from deepksoc.errors import DatasetError


def _dataset(paper, n=4, T=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    mean0, cov0, u = simulate.sample_ce_inputs(
        paper, n, T, input_signal=simulate.GaussianInput(std=0.2, mean=0.0),
        initial_mean=simulate.GaussianMean(std=1.0, mean=0.0),
        initial_cov=simulate.DiagUniformCov(low=0.1, high=1.0),
        generator=g)
    return simulate.rollout(paper, mean0, cov0, u)


def test_round_trip(tmp_path, paper):
    r = _dataset(paper)
    path = data.save(tmp_path / "d.npz", r.eta, r.u, {"system": paper.params(), "seed": 0})
    ds = data.load(path)
    assert torch.equal(ds.eta, r.eta) and torch.equal(ds.u, r.u)
    torch.testing.assert_close(ds.mean, r.mean)
    torch.testing.assert_close(ds.cov, r.cov)
    assert ds.eta.shape == (4, 7, 9) and ds.u.shape == (4, 6, 1) and ds.cov.shape == (4, 7, 3, 3)
    assert ds.meta["system"]["name"] == "paper"
    assert ds.meta["format_version"] == data.FORMAT_VERSION
    assert "paper" in ds.summary()


def _saved(tmp_path, paper):
    r = _dataset(paper)
    return data.save(tmp_path / "d.npz", r.eta, r.u, {"seed": 0})


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(DatasetError, match="no such dataset"):
        data.load(tmp_path / "nope.npz")


def test_truncated_file_is_refused(tmp_path, paper):
    path = _saved(tmp_path, paper)
    blob = path.read_bytes()
    for cut in (len(blob) // 3, len(blob) - 100, 10):
        path.write_bytes(blob[:cut])
        with pytest.raises(DatasetError, match="unreadable or truncated"):
            data.load(path)


def test_bit_flip_is_refused(tmp_path, paper):
    path = _saved(tmp_path, paper)
    blob = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("eta.npy")
    # flip a bit inside eta's payload (past its local header and .npy header)
    pos = info.header_offset + 30 + len(info.filename) + 128 + 40
    blob[pos] ^= 0x10
    path.write_bytes(bytes(blob))
    with pytest.raises(DatasetError, match="corrupted|unreadable"):
        data.load(path)


def _rewrite(path, mutate):
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays["__meta__"]).decode())
    mutate(arrays, meta)
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(path, **arrays)


def test_other_format_version_is_refused(tmp_path, paper):
    path = _saved(tmp_path, paper)
    _rewrite(path, lambda a, m: m.update(format_version=0))
    with pytest.raises(DatasetError, match="format version 0.*regenerate"):
        data.load(path)


def test_checksum_mismatch_is_refused(tmp_path, paper):
    path = _saved(tmp_path, paper)

    def tamper(a, m):
        a["u"] = a["u"] + 1.0

    _rewrite(path, tamper)
    with pytest.raises(DatasetError, match="checksum mismatch in array 'u'"):
        data.load(path)


def test_inconsistent_shapes_are_refused(tmp_path, paper):
    path = _saved(tmp_path, paper)

    def tamper(a, m):
        a["u"] = a["u"][:, :-1]
        m["shapes"]["u"] = list(a["u"].shape)
        m["sha256"]["u"] = __import__("hashlib").sha256(a["u"].tobytes()).hexdigest()

    _rewrite(path, tamper)
    with pytest.raises(DatasetError, match="disagree"):
        data.load(path)


def test_foreign_npz_and_pickles_are_refused(tmp_path):
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.zeros(3))
    with pytest.raises(DatasetError, match="not a deepksoc dataset"):
        data.load(foreign)
    evil = tmp_path / "evil.npz"
    np.savez(evil, __meta__=np.array([{"format_version": 1}], dtype=object))
    with pytest.raises(DatasetError, match="unreadable"):
        data.load(evil)


_WRITER = """
import sys, torch
from deepksoc import data
g = torch.Generator().manual_seed(0)
eta = torch.randn(40, 201, 9, generator=g, dtype=torch.float64)
eta[..., 3] = eta[..., 3].abs() + 1; eta[..., 6] = eta[..., 6].abs() + 1; eta[..., 8] = eta[..., 8].abs() + 1
u = torch.randn(40, 200, 1, generator=g, dtype=torch.float64)
data.save(sys.argv[1], eta, u, {"seed": 0})
"""


@pytest.mark.slow
def test_a_write_killed_before_its_rename_leaves_nothing_loadable(tmp_path):
    """Killed (deterministically: the kill point between the fsynced temporary copy and the
    rename) while an old version is in place: the old one stays, the copy is refused by name."""
    target = tmp_path / "big.npz"
    old = _dataset(systems.build("paper"))
    data.save(target, old.eta, old.u, {"seed": 1})
    proc = subprocess.run([sys.executable, "-c", _WRITER, str(target)], capture_output=True,
                          text=True, timeout=120,
                          env={**os.environ, "DEEPKSOC_KILL_AT": "write:big.npz"})
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert data.load(target).meta["seed"] == 1  # the old file, whole
    (part,) = tmp_path.glob(".big.npz.*.part")
    with pytest.raises(DatasetError, match="temporary file of an interrupted write"):
        data.load(part)


def test_save_creates_folders_and_replaces_atomically(tmp_path, paper):
    r = _dataset(paper)
    path = tmp_path / "a" / "b" / "d.npz"
    data.save(path, r.eta, r.u, {"seed": 1})
    r2 = _dataset(paper, seed=3)
    data.save(path, r2.eta, r2.u, {"seed": 3})
    assert data.load(path).meta["seed"] == 3
    assert not list(path.parent.glob("*.part"))
    assert os.listdir(path.parent) == ["d.npz"]


def test_written_files_get_the_usual_permissions(tmp_path, paper):
    import stat

    path = _saved(tmp_path, paper)
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
