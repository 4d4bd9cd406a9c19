"""The compiled / eager filter kernels of the rollouts, cached per system.

A rollout steps one kernel per time step: the unrolled scalar backend fused by
``torch.compile`` for small systems and large batches, the dense (LAPACK) backend
otherwise (see :mod:`deepksoc._linalg`).
"""

from __future__ import annotations

import functools
import math
import mmap
import weakref
from pathlib import Path

import torch
from torch import Tensor

from deepksoc import _linalg
from deepksoc.compiling import (
    PARALLEL_OPTIONS,
    RECOMPILE_LIMIT,  # noqa: F401 - the limit the tests check, beside the kernels it serves
    CompileMode,
    batch_last_dynamic,
    check_mode,
    fall_back,
    raise_recompile_limit,
    unrollable,
)
from deepksoc.errors import FilterDivergenceError
from deepksoc.simulate import kernel_cache, transitions
from deepksoc.systems.base import System

# Below this many trajectory-steps the eager dense kernel finishes before compilation would...
AUTO_COMPILE_MIN_WORK = 500_000
# ... unless the steps are many: eager, every step pays the Python overhead of its small ops
# (≈1 ms for the eKF, ≈4 ms for the UKF on this CPU), compiled a fraction of it.
AUTO_COMPILE_MIN_STEPS = 5_000

_KERNELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
# The steps also let the C++ compiler fuse multiply-adds (FMA): they are chains of them; 4%
# faster, and a fused multiply-add rounds once where the pair rounds twice.
COMPILE_OPTIONS = {**PARALLEL_OPTIONS, "cpp.enable_floating_point_contract_flag": "fast"}
_STEPS = {"ce": transitions.ce_eta_step_into, "measured": transitions.measured_eta_step,
          "measured_policy": transitions.measured_policy_step, "spread": transitions.spread_eta_step}
# From this batch size on the compiled CE step stores row by row into the rollout buffer
# (:func:`_ce_by_batch`); below it, the ten storage handles per step cost more than it saves.
ROWS_MIN_BATCH = 8192


def kernel(system: System, filt, which: str, compiled: bool, cache: Path | None = None):
    """The ``which`` ('ce', 'measured' or 'measured_policy') step of ``system`` under filter
    ``filt``, compiled or eager (cached per system, filter and kind); compiled with a ``cache``
    directory, a closed-loop kernel is the package kept there (:mod:`kernel_cache`)."""
    per_system = _KERNELS.setdefault(system, {})
    packaged = compiled and cache is not None and which in kernel_cache.PACKAGED
    key = (filt, which, compiled, cache if packaged else None)
    if key not in per_system:
        fn = _STEPS[which]
        if packaged:
            path = kernel_cache.package_path(cache, system, filt, which, COMPILE_OPTIONS)
            per_system[key] = kernel_cache.PackagedKernel(
                functools.partial(fn, _linalg.SCALAR, filt, system), path,
                kernel_cache.PACKAGED[which], COMPILE_OPTIONS)
        elif compiled:
            raise_recompile_limit()
            compiled_step = functools.partial(_compiled, system, filt)
            per_system[key] = (_ce_by_batch(compiled_step(transitions.ce_eta_step_into),
                                            compiled_step(transitions.ce_eta_step_into_rows))
                               if which == "ce" else compiled_step(fn))
        else:
            per_system[key] = functools.partial(fn, _linalg.DENSE, filt, system)
    return per_system[key]


def _compiled(system, filt, fn):
    """``fn`` bound to (scalar backend, filt, system), fused by torch.compile (lazily: nothing
    compiles until the first call)."""
    return batch_last_dynamic(torch.compile(functools.partial(fn, _linalg.SCALAR, filt, system),
                                        dynamic=None, fullgraph=True, options=COMPILE_OPTIONS))


def _ce_by_batch(stacked_fn, rows_fn):
    """(η_k, u_k, out_t) -> the compiled CE step; from ROWS_MIN_BATCH trajectories on, the
    row-wise one storing straight into the rows of out_t and returning the sum of η_{k+1}
    (None below).

    η_k and out_t are slices of one rollout buffer; dynamo treats views of one storage as
    aliased inputs and the compiled step then computes into a temporary and copies. They never
    overlap, so each is handed over as its own storage on the same memory (CPU tensors only:
    the simulator runs on the CPU), and the fused loop writes the buffer directly (1.3x)."""
    def call(eta_t, u_t, out_t):
        if eta_t.shape[-1] < ROWS_MIN_BATCH:
            return stacked_fn(eta_t, u_t, out_t)
        return rows_fn(_own_storage(eta_t), u_t, *(_own_storage(row) for row in out_t))

    return call


def _own_storage(t: Tensor) -> Tensor:
    return torch.from_numpy(t.numpy())


_STEP_ZERO: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def ce_step_zero(system: System, compile_mode: CompileMode, mean0: Tensor, cov0: Tensor,
                 u: Tensor, eta0_out: Tensor) -> Tensor | None:
    """η₀ into ``eta0_out`` (d, B) and u (B, T, m) time-major (T, m, B), by one compiled pass
    that also screens the inputs (:func:`transitions.ce_inputs_into`); None where the screen finds
    something wrong (or, under 'auto', compilation fails), and the caller's eager checks name
    it. For compiled rollouts of ROWS_MIN_BATCH trajectories and more, where the eager checks
    and the transposing copy cost as much as a third of the steps."""
    B, T, m = u.shape
    if system not in _STEP_ZERO:
        raise_recompile_limit()
        _STEP_ZERO[system] = torch.compile(
            functools.partial(transitions.ce_inputs_into, _linalg.SCALAR, system),
            # no FMA: the screen's Cholesky rounds as the eager check's does, so that a
            # singular Σ₀ the check refuses cannot pass as barely positive definite
            dynamic=None, fullgraph=True, options=PARALLEL_OPTIONS)
    u_t = torch.empty(T, m, B, dtype=u.dtype)
    rows = [_own_storage(row) for row in eta0_out]
    # B (and T) dynamic, the state sizes constants, as for the steps (:func:`batch_last_dynamic`)
    for a, dims in [(mean0, (0,)), (cov0, (0,)), (u, (0, 1)), (u_t, (0, 2))] + [(r, (0,)) for r in rows]:
        for dim in dims:
            torch._dynamo.maybe_mark_dynamic(a, dim)
    try:
        screen = _STEP_ZERO[system](mean0, cov0, u, u_t, *rows)
    except Exception as exc:  # noqa: BLE001 - compiler failures come in many types
        fall_back(exc, compile_mode, "checking the rollout's inputs eagerly")
        return None
    total, asymmetry = screen.tolist()
    return u_t if math.isfinite(total) and asymmetry <= 0 else None


def use_compiled(system: System, batch: int, steps: int, compile: CompileMode) -> bool:
    """Whether a rollout of ``batch`` trajectories of ``steps`` steps runs the compiled kernel."""
    fits = unrollable(system, check_mode(compile))
    if compile == "auto":
        return fits and (batch * steps >= AUTO_COMPILE_MIN_WORK or steps >= AUTO_COMPILE_MIN_STEPS)
    return bool(compile)


def run_kernel(system, filt, which, compiled, compile_mode, *args, cache: Path | None = None):
    """Call the kernel; an 'auto' compile that fails falls back to eager with a warning."""
    try:
        return kernel(system, filt, which, compiled, cache)(*args), compiled
    except Exception as exc:  # noqa: BLE001 - compiler failures come in many types
        if not compiled:
            raise
        fall_back(exc, compile_mode, "running the eager kernel")
        return kernel(system, filt, which, False)(*args), False



# Rollout buffers from this size on are mapped with transparent huge pages where the OS offers
# them (Linux "madvise" mode) and touched, page by page on every thread, before the kernels
# write them: the first touch of fresh memory (the OS zeroing each page) was a third of a large
# CE rollout. Left to the kernels, it costs twice the pre-touch: their threads fault on the
# same pages while one of them zeroes it.
HUGE_PAGE_MIN_BYTES = 8 << 20


def fresh_buffer(shape: tuple[int, ...], dtype: torch.dtype) -> Tensor:
    """An uninitialised CPU tensor for a rollout's output; when large, huge-page backed and
    already faulted in."""
    nbytes = math.prod(shape) * torch.empty((), dtype=dtype).element_size()
    if nbytes < HUGE_PAGE_MIN_BYTES or not hasattr(mmap, "MADV_HUGEPAGE"):
        return torch.empty(shape, dtype=dtype)
    mapped = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    mapped.madvise(mmap.MADV_HUGEPAGE)
    # the tensor holds the mapping: it is unmapped when the last view of the tensor goes
    out = torch.frombuffer(mapped, dtype=dtype)
    # one byte per base page: torch splits the fill across its threads, each faulting its own
    out.view(torch.uint8)[:: mmap.PAGESIZE].fill_(0)
    return out.view(shape)


def first_bad_step(out: Tensor) -> Tensor:
    """out (T+1, d, B) -> (B,) first step with a non-finite entry, -1 where none."""
    bad = ~torch.isfinite(out).all(1)  # (T+1, B)
    any_bad = bad.any(0)
    first = bad.to(torch.int8).argmax(0)
    return torch.where(any_bad, first, torch.full_like(first, -1))


def raise_on_divergence(out: Tensor, what: str) -> None:
    """FilterDivergenceError naming the trajectories and first steps of ``out`` (T+1, d, B)
    that hold a non-finite entry (the kernels mark a lost positive definiteness with NaN)."""
    # One contiguous reduction: a NaN or inf anywhere makes the sum non-finite; only then
    # pay for the elementwise scan (which also tells an overflowing sum of finite values apart).
    if bool(torch.isfinite(out.sum())):
        return
    first = first_bad_step(out)
    idx = (first >= 0).nonzero().flatten()
    if idx.numel() == 0:
        return  # every entry is finite: only the sum overflowed
    steps = first[idx]
    raise FilterDivergenceError(
        f"{what}: the covariance lost positive definiteness (or the mean became non-finite) "
        f"in {idx.numel()} of {first.numel()} trajectories; first: trajectory "
        f"{int(idx[0])} at step {int(steps[0])}. Check the system's Jacobians and noise "
        f"covariances, or shorten the horizon if the plant is unstable.",
        trajectories=idx.tolist(),
        steps=steps.tolist(),
    )
