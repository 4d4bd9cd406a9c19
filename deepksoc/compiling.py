"""How deepksoc asks torch.compile for a kernel: the modes a caller chooses between, the options
every kernel shares, and what happens when compilation fails.

Foundation code: the filters (the particle filter's fused step) and the rollouts both compile.
"""

from __future__ import annotations

import warnings
from typing import Literal

import torch

from deepksoc import _linalg
from deepksoc.errors import ConfigError

CompileMode = bool | Literal["auto"]
# The C++ backend decides from the batch size seen at compilation whether a loop is worth
# threads; kernels are cached across processes and serve every batch size, so one compiled for
# a small batch would run a large one on one core. Always emit the parallel loop instead and
# let OpenMP size the team at run time.
PARALLEL_OPTIONS = {"cpp.dynamic_threads": True}
# Dynamo caches compilations per code object, and every kernel is a step function bound to a
# (system, filter): a process that compiles for several systems and filters (each with its
# batch-size specialisations) shares one recompile limit among all of them, and the default (8)
# then makes a fullgraph kernel fail. Raised, never lowered, when compiling.
RECOMPILE_LIMIT = 64


def check_mode(compile, key: str = "compile") -> CompileMode:
    """``compile`` if it is True, False or 'auto'; refused by ``key`` otherwise."""
    if not (compile is True or compile is False or compile == "auto"):
        raise ConfigError(f"{key} must be True, False or 'auto', got {compile!r}")
    return compile


def unrollable(system, compile: CompileMode, key: str = "compile") -> bool:
    """Whether ``system``'s kernels fit the unrolled backend the compiled steps run on (state
    and output dims <= :data:`deepksoc._linalg.UNROLL_MAX_DIM`); ``compile=True`` on one that
    does not is refused by ``key``."""
    fits = max(system.state_dim, system.output_dim) <= _linalg.UNROLL_MAX_DIM
    if compile is True and not fits:
        raise ConfigError(
            f"{key}=True needs state and output dims <= {_linalg.UNROLL_MAX_DIM} (got "
            f"n={system.state_dim}, p={system.output_dim}); use {key}=False")
    return fits


def batch_last_dynamic(compiled_fn):
    """Mark only the batch (last) dimension of every argument dynamic: one compilation serves
    every batch size, while the state sizes stay constants the compiler unrolls (with every
    dimension symbolic, reductions over the state become loops and the kernel ~1.5x slower)."""
    def call(*args):
        for a in args:
            torch._dynamo.maybe_mark_dynamic(a, a.dim() - 1)
        return compiled_fn(*args)

    return call


def raise_recompile_limit() -> None:
    config = torch._dynamo.config
    config.recompile_limit = max(config.recompile_limit, RECOMPILE_LIMIT)


def fall_back(exc: Exception, compile_mode: CompileMode, instead: str, stacklevel: int = 4) -> None:
    """Re-raise a compilation failure under compile=True; under 'auto', warn and let the
    caller go on eagerly (``instead`` says how)."""
    if compile_mode is True:
        raise exc
    warnings.warn(f"torch.compile failed ({type(exc).__name__}: {exc}); {instead}. Pass "
                  f"compile=False to silence this.", RuntimeWarning, stacklevel=stacklevel)
