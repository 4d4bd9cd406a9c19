"""C kernels shipped as source (``deepksoc/native/*.c``), built on first use by the C compiler
that ``torch.compile`` needs on the CPU anyway, kept in a cache folder and loaded by ctypes.

A kernel is built for this CPU (``-march=native``) with floating-point contraction off, so its
arithmetic is the IEEE operations its source writes, in its order; the built library's name
holds a digest of the source, the flags, the compiler and the CPU, so an edited source or
another machine builds its own. The library is written beside its final name and renamed into
place: a process killed while building leaves no half library, and two processes building
at once each rename a complete one. Where no compiler works, :func:`load` warns once and
returns None, and the caller computes the same numbers in Python.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import time
import warnings
from importlib import resources
from pathlib import Path

from deepksoc._faults import checkpoint

FLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-shared", "-fPIC")
CACHE_ENV = "DEEPKSOC_NATIVE_CACHE"


def cache_dir() -> Path:
    """``$DEEPKSOC_NATIVE_CACHE``, else ``$XDG_CACHE_HOME/deepksoc/native`` (~/.cache)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "deepksoc" / "native"


def _cpu() -> str:
    """What ``-march=native`` builds for: the CPU's model and feature flags where Linux says."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor() or platform.machine()
    keep = [ln for ln in lines if ln.startswith(("model name", "flags", "Features", "CPU part"))]
    return "\n".join(dict.fromkeys(keep))


def _compiler() -> str | None:
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


@functools.cache
def load(name: str) -> ctypes.CDLL | None:
    """The built library of ``deepksoc/native/<name>.c`` (built now where not in the cache),
    or None with a warning where it cannot be built here."""
    source = resources.files("deepksoc.native").joinpath(f"{name}.c").read_text()
    cc = _compiler()
    if cc is None:
        return _unavailable(name, "no C compiler found (set CC)")
    digest = hashlib.sha256("\0".join((source, *FLAGS, cc, _cpu())).encode()).hexdigest()[:16]
    path = cache_dir() / f"{name}-{digest}.so"
    if not path.exists():
        try:
            _build(name, cc, source, path)
        except subprocess.CalledProcessError as exc:
            return _unavailable(name, f"{cc} failed: {(exc.stderr or str(exc)).strip()[:500]}")
        except OSError as exc:  # the cache folder (or the compiler's executable) unusable
            return _unavailable(name, f"building into {path.parent} failed: {exc} (set "
                                      f"{CACHE_ENV} to a writable folder)")
    return ctypes.CDLL(str(path))


STALE_BUILD_S = 600.0  # a build takes under a second: a temporary folder this old was killed


def _build(name: str, cc: str, source: str, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_builds(path.parent)
    with tempfile.TemporaryDirectory(dir=path.parent, prefix=".build-") as tmp:
        src = Path(tmp) / "kernel.c"
        src.write_text(source)
        out = Path(tmp) / path.name
        subprocess.run([cc, *FLAGS, "-o", str(out), str(src)], check=True, capture_output=True,
                       text=True)
        checkpoint(f"native:{name}")  # a test's kill point: built, not yet in place
        os.replace(out, path)


def _remove_stale_builds(folder: Path) -> None:
    """The temporary folders of builds killed before they ended (:data:`STALE_BUILD_S` old):
    another process's build in progress is younger, and is left alone."""
    now = time.time()
    for tmp in folder.glob(".build-*"):
        with contextlib.suppress(OSError):  # removed by another process meanwhile
            if now - tmp.stat().st_mtime > STALE_BUILD_S:
                shutil.rmtree(tmp)


def _unavailable(name: str, why: str) -> None:
    warnings.warn(f"the C kernel '{name}' cannot be built here ({why}); deepksoc computes the "
                  f"same numbers in Python instead, more slowly", UserWarning, stacklevel=3)
    return None
