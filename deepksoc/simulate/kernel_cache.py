"""Closed-loop kernels compiled ahead of time and kept on disk (AOTInductor packages).

``torch.compile`` caches its generated code on disk, but every process still traces each kernel
again (about 9 s for the fused closed-loop step, measured in docs/speed.md) and every call pays
its guards and wrappers (about 0.4 ms at a thousand trajectories). A kernel exported once and
compiled into a package loads in milliseconds in any later process and is called through a
thin runner; the package's arithmetic is the same generated code, so its results are those of
the ``torch.compile`` kernel bit for bit. Building a package costs about a minute, once per
(system, filter, kernel, source of deepksoc and of the system's class, torch version): worth it
for repeated runs (sweeps, benchmarks), not for one, so it is asked for by naming a directory
(``eval.kernel_cache``).
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import json
import os
import warnings
from pathlib import Path

import torch

from deepksoc.errors import ConfigError

# The kernels that can be packaged, and for each the positions of its arguments that carry no
# batch dimension (every other argument's last dimension is the batch's).
PACKAGED = {"measured": frozenset(), "measured_policy": frozenset({2})}
# The smallest batch a package serves (the closed loop pads its batches to whole vector blocks,
# so it never calls one with fewer).
MIN_BATCH = 2


def directory(value, key: str = "eval.kernel_cache") -> Path | None:
    """The cache directory of setting ``key`` (created where missing), or None."""
    if value is None:
        return None
    if not isinstance(value, (str, os.PathLike)) or not str(value):
        raise ConfigError(f"{key} must be a directory path or null, got {value!r}")
    path = Path(value).expanduser()
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{key}: {path} exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{key}: cannot create the directory {path} ({exc})") from exc
    return path


def package_path(cache: Path, system, filt, which: str, options: dict) -> Path:
    """Where the package of this kernel lives: a name that changes with anything that changes
    the kernel's code or its constants."""
    identity = {"kernel": which, "system": system.params(), "filter": repr(filt),
                "dtype": str(system.dtype), "torch": torch.__version__, "options": options,
                "source": _source_digest(type(system))}
    digest = hashlib.sha256(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()
    return cache / f"{which}-{system.name}-{filt.name}-{digest[:24]}.pt2"


@functools.cache
def _source_digest(system_class: type) -> str:
    """A digest of deepksoc's sources and of the modules of the system's class and its bases
    (a user's system lives outside the package)."""
    root = Path(__file__).resolve().parents[1]
    files = sorted(root.rglob("*.py"))
    for cls in inspect.getmro(system_class):
        source = inspect.getsourcefile(cls) if cls.__module__ != "builtins" else None
        if source and root not in Path(source).resolve().parents:
            files.append(Path(source))
    h = hashlib.sha256()
    for f in files:
        h.update(str(f.relative_to(root) if root in f.resolve().parents else f).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


class PackagedKernel:
    """A kernel loaded from its package at ``path``; built there from ``fn`` on the first call
    where it is missing (or unreadable: rebuilt with a warning). Written to a temporary name
    and moved into place, so that a killed build leaves no half-written package."""

    def __init__(self, fn, path: Path, unbatched: frozenset, options: dict):
        self.fn, self.path, self.unbatched, self.options = fn, path, unbatched, options
        self.runner = None
        self.built = False  # whether this process built the package (the tests read it)

    def __call__(self, *args):
        if self.runner is None:
            self.runner = self._load() or self._build(args)
        return tuple(self.runner.boxed_run(list(args)))

    def _load(self):
        if not self.path.exists():
            return None
        try:
            return _loader(self.path)
        except Exception as exc:  # noqa: BLE001 - a damaged package fails in many ways
            warnings.warn(f"kernel cache: {self.path} could not be loaded "
                          f"({type(exc).__name__}: {exc}); rebuilding it", RuntimeWarning,
                          stacklevel=3)
            return None

    def _build(self, args):
        batch = torch.export.Dim("batch", min=MIN_BATCH)
        shapes = tuple(None if i in self.unbatched else {a.dim() - 1: batch}
                       for i, a in enumerate(args))
        partial = self.path.with_name(f"{self.path.stem}.{os.getpid()}.partial.pt2")
        try:
            with warnings.catch_warnings():
                # torch's own pytree deprecation, raised inside export: nothing the user can act on
                warnings.filterwarnings("ignore", category=FutureWarning, message=".*LeafSpec")
                program = torch.export.export(_Step(self.fn), args, dynamic_shapes=(shapes,))
                # a copy: the compiler adds its own keys to the dict it is given
                torch._inductor.aoti_compile_and_package(program, package_path=str(partial),
                                                         inductor_configs=dict(self.options))
            os.replace(partial, self.path)
        finally:
            partial.unlink(missing_ok=True)
        self.built = True
        return _loader(self.path)


def _loader(path: Path):
    """The package's runner, called with the flat list of the kernel's tensors. Straight from
    the C++ loader: ``torch._inductor.aoti_load_package`` wraps the same object after importing
    the compiler (2 s of a 3-s load, measured), which a run that only loads does not need."""
    return torch._C._aoti.AOTIModelPackageLoader(str(path), "model", False, 1, -1)


class _Step(torch.nn.Module):
    """The kernel as the module torch.export takes."""

    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    def forward(self, *args):
        return self.fn(*args)
