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
SHOWN = 5  # differing fields a message lists, one per line


# fields older records lack; compared only where the record has them
LATER_FIELDS = ("arguments",)


def differing_fields(recorded: dict[str, Any], current: dict[str, Any],
                     prefix: str = "") -> list[str]:
    """Names of the parameters whose recorded and current values differ (arrays to 1e-12),
    nested ones dotted (``arguments.dt``)."""
    out = []
    for key in sorted(set(recorded) | set(current)):
        if not prefix and key in LATER_FIELDS and key not in recorded:
            continue
        a, b = recorded.get(key), current.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += differing_fields(a, b, f"{prefix}{key}.")
        elif _numeric(a) and _numeric(b):
            try:
                x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
            except ValueError:
                out.append(prefix + key)
                continue
            if x.shape != y.shape or not np.allclose(x, y, rtol=RTOL, atol=RTOL):
                out.append(prefix + key)
        elif a != b:
            out.append(prefix + key)
    return out


def _numeric(value) -> bool:
    return isinstance(value, (list, int, float)) and not isinstance(value, bool)


def _field(record: dict, dotted: str):
    for part in dotted.split("."):
        record = record.get(part) if isinstance(record, dict) else None
    return record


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
    shown = fields[:SHOWN]
    detail = "".join(f"\n  {f}: {_show(_field(recorded, f))} there, {_show(_field(current, f))} here"
                     for f in shown)
    more = f"\n  ... and {len(fields) - SHOWN} more" if len(fields) > SHOWN else ""
    message = (f"{what} was made for system '{recorded.get('name')}', the configured system is "
               f"'{system.name}'; they differ in {len(fields)} field(s):{detail}{more}")
    if allow:
        warnings.warn(f"{message}\ngoing on ({key}=true)", UserWarning, stacklevel=2)
        return
    raise SystemMismatchError(f"{message}\nConfigure the same system (system="
                              f"{recorded.get('name')} with its parameters), or set {key}=true "
                              f"to go on anyway", fields=fields)
