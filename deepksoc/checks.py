"""Input validation shared by the public entry points.

Each check raises a typed error from :mod:`deepksoc.errors` that names the
argument and, for batched inputs, the first offending batch index.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Sequence
from enum import Enum

import torch
from torch import Tensor

from deepksoc import _linalg
from deepksoc.errors import ConfigError, CovarianceError, NonFiniteError, ShapeError

SYMMETRY_RTOL = 1e-8


def as_tensor(name: str, value, dtype: torch.dtype, device=None) -> Tensor:
    """Convert lists/arrays/tensors to a tensor of ``dtype``, naming ``name`` if that fails."""
    try:
        out = torch.as_tensor(value, dtype=dtype, device=device)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ShapeError(f"{name}: cannot be read as a {dtype} array ({exc})") from exc
    return out


def shape(name: str, x: Tensor, expected: Sequence[int | None]) -> None:
    """Check ``x.shape`` against ``expected``; ``None`` matches any size."""
    if not isinstance(x, Tensor):
        raise ShapeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    ok = x.dim() == len(expected) and all(
        e is None or e == s for e, s in zip(expected, x.shape)
    )
    if not ok:
        want = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
        raise ShapeError(f"{name}: expected shape {want}, got {tuple(x.shape)}")


def finite(name: str, x: Tensor) -> None:
    # A NaN or inf anywhere makes the sum non-finite; only then pay for the elementwise scan
    # (which also tells overflowing-but-finite sums apart).
    if x.numel() and bool(torch.isfinite(x.sum())):
        return
    if not bool(torch.isfinite(x).all()):
        bad = (~torch.isfinite(x)).nonzero()[0].tolist()
        where = f" at index {tuple(bad)}" if bad else ""
        raise NonFiniteError(f"{name}: contains NaN or inf{where}")


def spd_matrix(name: str, m: Tensor) -> None:
    """A single (n, n) matrix must be finite, symmetric and positive definite."""
    finite(name, m)
    if m.dim() != 2 or m.shape[0] != m.shape[1]:
        raise ShapeError(f"{name}: expected a square matrix, got shape {tuple(m.shape)}")
    _symmetric(name, m)
    eig_min = float(torch.linalg.eigvalsh(m).min())
    if not eig_min > 0:
        raise CovarianceError(
            f"{name}: must be positive definite, smallest eigenvalue is {eig_min:.3g}"
        )


def psd_matrix(name: str, m: Tensor, atol: float = 1e-12) -> None:
    """A single (n, n) matrix must be finite, symmetric and positive semi-definite."""
    finite(name, m)
    if m.dim() != 2 or m.shape[0] != m.shape[1]:
        raise ShapeError(f"{name}: expected a square matrix, got shape {tuple(m.shape)}")
    _symmetric(name, m)
    eig_min = float(torch.linalg.eigvalsh(m).min())
    scale = max(1.0, float(m.abs().max()))
    if eig_min < -atol * scale:
        raise CovarianceError(
            f"{name}: must be positive semi-definite, smallest eigenvalue is {eig_min:.3g}"
        )


def spd_batch(name: str, m: Tensor) -> Tensor:
    """A batch (B, n, n) of covariances: finite, symmetric, positive definite; names the index.

    Returns vech of the lower Cholesky factors (B, n(n+1)/2), the test of definiteness, which
    callers that encode η reuse instead of factorising again."""
    finite(name, m)
    asym = (m - m.transpose(-1, -2)).abs().amax(dim=(-1, -2))
    bad = (asymmetry_excess(m, asym) > 0).nonzero()
    if bad.numel():
        i = int(bad[0, 0])
        raise CovarianceError(
            f"{name}[{i}]: not symmetric (max |S - S^T| = {float(asym[i]):.3g})"
        )
    ell = _linalg.cholesky_vech(m)
    bad = (~torch.isfinite(ell).all(-1)).nonzero()
    if bad.numel():
        i = int(bad[0, 0])
        eig_min = float(torch.linalg.eigvalsh(m[i]).min())
        raise CovarianceError(
            f"{name}[{i}]: not positive definite (smallest eigenvalue {eig_min:.3g}); "
            f"{bad.shape[0]} of {m.shape[0]} matrices fail"
        )
    return ell


def asymmetry_excess(m: Tensor, asym: Tensor | None = None) -> Tensor:
    """(B, n, n) -> (B,): max |S − Sᵀ| beyond the tolerance :func:`spd_batch` allows (> 0:
    refused). Pure tensor code, so the compiled rollouts screen their priors with it."""
    if asym is None:
        asym = (m - m.transpose(-1, -2)).abs().amax(dim=(-1, -2))
    return asym - SYMMETRY_RTOL * m.abs().amax(dim=(-1, -2)).clamp_min(1.0)


def _symmetric(name: str, m: Tensor) -> None:
    asym = float((m - m.T).abs().max())
    if asym > SYMMETRY_RTOL * max(1.0, float(m.abs().max())):
        raise CovarianceError(f"{name}: not symmetric (max |M - M^T| = {asym:.3g})")


# -- settings -----------------------------------------------------------------------------

def option(kind: type[Enum], key: str, value) -> Enum:
    """``value`` (a member of the Enum ``kind`` or its name) as a member; ConfigError naming the
    setting ``key`` and the choices otherwise."""
    try:
        return kind(getattr(value, "value", value))
    except ValueError:
        raise ConfigError(f"{key} must be one of {[k.value for k in kind]}, got {value!r}") from None


def integer(key: str, value, *, minimum: int) -> int:
    """An integer setting (a bool is none) of at least ``minimum``."""
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ConfigError(f"{key} must be an integer >= {minimum}, got {value!r}")
    return value


def positive_int(key: str, value) -> int:
    """A setting that counts something and must be at least 1 (a bool is no count)."""
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ConfigError(f"{key} must be a positive integer, got {value!r}")
    return value


def count(key: str, value) -> int:
    """A setting that counts something and may be 0 (a bool is no count)."""
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ConfigError(f"{key} must be a non-negative integer, got {value!r}")
    return value


def finite_number(key: str, value, *, minimum: float | None = None, strict: bool = False) -> float:
    """A real setting (not a bool), finite, and ``>= minimum`` (``> minimum`` when ``strict``)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and minimum is not None:
        ok = value > minimum if strict else value >= minimum
    if not ok:
        bound = "" if minimum is None else f" {'>' if strict else '>='} {minimum:g}"
        raise ConfigError(f"{key} must be a finite number{bound}, got {value!r}")
    return float(value)


def outside_stacklevel() -> int:
    """The ``stacklevel`` of ``warnings.warn`` (called by the function calling this) at which the
    warning is attributed to the first caller outside deepksoc: the user's line, not ours."""
    package = os.path.dirname(os.path.abspath(__file__))
    frame, level = sys._getframe(2), 2
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(package):
        frame, level = frame.f_back, level + 1
    return level
