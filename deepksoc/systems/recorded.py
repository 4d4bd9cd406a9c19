"""Files know the system they were made for: a dataset records ``System.params()`` in its
metadata, a model the system of its data, a checkpoint the system of its training run. A step
that reads one compares that record with the configured system and refuses another one."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from deepksoc.errors import SystemMismatchError
from deepksoc.systems.base import System

RTOL = 1e-12


def differing_fields(recorded: dict[str, Any], current: dict[str, Any]) -> list[str]:
    """Names of the parameters whose recorded and current values differ (arrays to 1e-12)."""
    out = []
    for key in sorted(set(recorded) | set(current)):
        a, b = recorded.get(key), current.get(key)
        if isinstance(a, (list, int, float)) and isinstance(b, (list, int, float)) \
                and not isinstance(a, bool) and not isinstance(b, bool):
            try:
                x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
            except ValueError:
                out.append(key)
                continue
            if x.shape != y.shape or not np.allclose(x, y, rtol=RTOL, atol=RTOL):
                out.append(key)
        elif a != b:
            out.append(key)
    return out


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def check(recorded: dict[str, Any] | None, system: System, what: str, *, allow: bool,
          key: str = "allow_system_mismatch") -> None:
    """Refuse ``what`` (a file, named in the message) if it records another system than ``system``.

    Args:
        recorded: the file's record (``System.params()`` of its system), or None/{} if it has none.
        allow: the entry point's ``allow_system_mismatch``: warn instead of refusing.
        key: how the caller spells that setting, for the message.
    Raises:
        SystemMismatchError naming both systems and every differing field.
    """
    current = system.params()
    if not recorded:
        warnings.warn(f"{what} records no system; cannot check that it was made for "
                      f"'{system.name}'", UserWarning, stacklevel=2)
        return
    fields = differing_fields(recorded, current)
    if not fields:
        return
    detail = "; ".join(f"{f}: {_show(recorded.get(f))} there, {_show(current.get(f))} here"
                       for f in fields)
    message = (f"{what} was made for system '{recorded.get('name')}', the configured system is "
               f"'{system.name}'; they differ in {', '.join(fields)} ({detail})")
    if allow:
        warnings.warn(f"{message}; going on ({key}=true)", UserWarning, stacklevel=2)
        return
    raise SystemMismatchError(f"{message}. Configure the same system (system="
                              f"{recorded.get('name')} with its parameters), or set {key}=true "
                              f"to go on anyway", fields=fields)
