"""The dataset file: an uncompressed ``.npz`` of float64 arrays plus JSON metadata.

Layout (``FORMAT_VERSION`` 1):

    eta   (N, T+1, d)    information state η = [x, vech L] (CE mode)
    u     (N, T, m)      inputs
    mean  (N, T+1, n)    x^p_k
    cov   (N, T+1, n, n) Σ^p_{k|k-1}
    __meta__             UTF-8 JSON: format_version, deepksoc version, system
                         (name and parameters), generator settings, seed, shapes,
                         and the sha256 of every array

Loading never unpickles (``allow_pickle=False``), checks the version, the
shapes against each other and against the metadata, and every checksum, so a
truncated, bit-flipped or foreign file is refused with the reason. Writing goes
to a temporary file in the same folder, fsynced, then renamed over the target:
a reader sees either the old file, the complete new one, or none.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from deepksoc import __version__, filters, info_state
from deepksoc._atomic import atomic_write, readable
from deepksoc.errors import DatasetError

FORMAT_VERSION = 1
ARRAYS = ("eta", "u", "mean", "cov")
META_KEY = "__meta__"


@dataclass
class Dataset:
    """A loaded dataset; tensors are float64 and batch first."""

    eta: Tensor
    u: Tensor
    mean: Tensor
    cov: Tensor
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_traj(self) -> int:
        return self.eta.shape[0]

    @property
    def horizon(self) -> int:
        return self.u.shape[1]

    @property
    def filter(self):
        """The filter whose CE dynamics the dataset holds (its metadata's record)."""
        return filters.from_record(self.meta.get("filter"))

    def summary(self) -> str:
        n = self.mean.shape[-1]
        tr = torch.diagonal(self.cov, dim1=-2, dim2=-1).sum(-1)
        sys_name = self.meta.get("system", {}).get("name", "?")
        lines = [
            f"dataset: system={sys_name}  filter={self.filter.describe()}  "
            f"trajectories N={self.n_traj}  horizon T={self.horizon}  "
            f"state n={n}  eta d={self.eta.shape[-1]}  input m={self.u.shape[-1]}",
            f"  seed={self.meta.get('seed')}  format v{self.meta.get('format_version')}  "
            f"deepksoc {self.meta.get('deepksoc_version')}",
            f"  x^p:    mean {self.mean.mean():+.3f}  std {self.mean.std():.3f}  "
            f"range [{self.mean.min():+.3f}, {self.mean.max():+.3f}]",
            f"  tr Σ:   mean {tr.mean():.3f}  min {tr.min():.3f}  max {tr.max():.3f}",
            f"  u:      mean {self.u.mean():+.3f}  std {self.u.std():.3f}",
        ]
        return "\n".join(lines)


def _sha256(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def save(path: str | os.PathLike, eta: Tensor, u: Tensor, meta: dict[str, Any]) -> Path:
    """Write a dataset atomically. ``mean`` and ``cov`` are derived from ``eta``.

    Args:
        path: target file (``.npz``); its folder is created.
        eta: (N, T+1, d); u: (N, T, m).
        meta: JSON-able description (system, generator settings, seed, ...).
    Returns:
        the path written.
    """
    path = Path(path)
    mean, cov = info_state.decode(eta)
    arrays = {
        "eta": eta.detach().cpu().double().numpy(),
        "u": u.detach().cpu().double().numpy(),
        "mean": mean.detach().cpu().double().numpy(),
        "cov": cov.detach().cpu().double().numpy(),
    }
    _check_shapes({k: v.shape for k, v in arrays.items()}, str(path))
    full_meta = dict(meta)
    full_meta.update(
        format_version=FORMAT_VERSION,
        deepksoc_version=__version__,
        shapes={k: list(v.shape) for k, v in arrays.items()},
        sha256={k: _sha256(v) for k, v in arrays.items()},
    )
    try:
        meta_bytes = json.dumps(full_meta, sort_keys=True).encode()
    except TypeError as exc:
        raise DatasetError(f"dataset metadata is not JSON-serialisable: {exc}") from exc
    arrays[META_KEY] = np.frombuffer(meta_bytes, dtype=np.uint8)
    return atomic_write(path, lambda fh: np.savez(fh, **arrays))


def _check_is_zip(path) -> None:
    """A dataset is a zip archive (.npz); anything else (a text file, a single .npy array)
    would reach numpy's pickle fallback and be reported as "pickled (object) data"."""
    with open(path, "rb") as fh:
        head = fh.read(6)
    if head.startswith(b"PK"):
        return
    kind = ("a single NumPy array (.npy)" if head.startswith(b"\x93NUMPY") else
            f"a file that starts with {head!r}")
    raise DatasetError(f"{path}: not a deepksoc dataset: datasets are .npz (zip) archives "
                       f"written by python -m deepksoc.simulate, and this is {kind}")


def read_meta(path: str | os.PathLike) -> dict[str, Any]:
    """A dataset's metadata alone (its arrays neither read nor verified: :func:`load` does)."""
    with np.load(path, allow_pickle=False) as npz:
        return json.loads(bytes(npz[META_KEY]).decode())


def load(path: str | os.PathLike) -> Dataset:
    """Read and verify a dataset written by :func:`save`.

    Raises:
        DatasetError: the file is missing, not a dataset, truncated, corrupted (checksum
        mismatch), of another format version, or its arrays disagree in shape.
    """
    path = readable(path, "dataset", DatasetError, "generate one with python -m deepksoc.simulate")
    _check_is_zip(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = set(npz.files)
            if META_KEY not in names:
                raise DatasetError(f"{path}: not a deepksoc dataset (no {META_KEY} entry)")
            meta = json.loads(bytes(npz[META_KEY]).decode())
            version = meta.get("format_version")
            if version != FORMAT_VERSION:
                raise DatasetError(
                    f"{path}: dataset format version {version!r}, this deepksoc reads "
                    f"version {FORMAT_VERSION}; regenerate it with python -m deepksoc.simulate"
                )
            missing = [k for k in ARRAYS if k not in names]
            if missing:
                raise DatasetError(f"{path}: dataset lacks arrays {missing}")
            arrays = {k: npz[k] for k in ARRAYS}
    except DatasetError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, UnicodeDecodeError,
            json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: unreadable or truncated dataset ({type(exc).__name__}: {exc})") from exc
    for k, a in arrays.items():
        if a.dtype != np.float64:
            raise DatasetError(f"{path}: array '{k}' has dtype {a.dtype}, expected float64")
        declared = meta.get("shapes", {}).get(k)
        if list(a.shape) != declared:
            raise DatasetError(f"{path}: array '{k}' has shape {list(a.shape)}, metadata says {declared}")
        if _sha256(a) != meta.get("sha256", {}).get(k):
            raise DatasetError(f"{path}: checksum mismatch in array '{k}': the file is corrupted")
    _check_shapes({k: a.shape for k, a in arrays.items()}, str(path))
    return Dataset(**{k: torch.from_numpy(a) for k, a in arrays.items()}, meta=meta)


def _check_shapes(shapes: dict[str, tuple[int, ...]], where: str) -> None:
    eta, u, mean, cov = (tuple(shapes[k]) for k in ARRAYS)
    if len(eta) != 3 or len(u) != 3 or len(mean) != 3 or len(cov) != 4:
        raise DatasetError(f"{where}: arrays have the wrong number of dimensions: {shapes}")
    N, T1, d = eta
    n = mean[-1]
    if (u[0], u[1] + 1) != (N, T1) or mean[:2] != (N, T1) or cov != (N, T1, n, n):
        raise DatasetError(f"{where}: arrays disagree in trajectories or steps: {shapes}")
    if d != info_state.eta_dim(n):
        raise DatasetError(f"{where}: eta has {d} entries, expected {info_state.eta_dim(n)} for n={n}")
