"""Standard normals keyed by (seed, stream, step, attempt): Philox4x32-10 (Salmon et al., SC
2011) and Box–Muller, drawn many seeds at once.

Seed b's vector at step t is made of the pairs q = 0, 1, … of Philox's output for the counter
(t, q, stream, attempt) under the key (the seed's low and high 32 bits): each pair's four words
give two 53-bit uniforms u₁ ∈ (0, 1] and an angle 2π·u₂, and z = √(−2 ln u₁)·(cos, sin). The
logarithm and the quarter-turn sine and cosine are series written here with +, −, ×, ÷ and √
alone (no libm): IEEE operations, exact to rounding on every CPU. So a seed's numbers are a
function of its counter alone, the same at any batch size, order, horizon or thread count and
on any machine, and the C kernel (:mod:`deepksoc._native`, ``native/philox.c``) that draws
them fast computes what :func:`reference` (numpy, the same operations in the same order) does
(equal here; the tests allow two ulps, as for any two code paths). The key's words and the
counter's are those of Random123's known-answer tests.
"""

from __future__ import annotations

import ctypes
import functools
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch

from deepksoc import _native
from deepksoc.errors import ConfigError

M32 = 0xFFFFFFFF
_MUL = (0xD2511F53, 0xCD9E8D57)
_WEYL = (0x9E3779B9, 0xBB67AE85)
ROUNDS = 10
# fdlibm's split of ln 2 (the high part's low bits zero, so e·LN2_HI is exact for |e| < 2¹¹)
LN2_HI, LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
# ln m = 2 atanh(s), s = (m − 1)/(m + 1), |s| ≤ 0.1716 for m ∈ [√½, √2): 12 odd terms reach
# |s|²⁴/25 < 10⁻¹⁹; cos and sin on [0, π/2) by Taylor to degree 24 and 25 (< 10⁻¹⁸)
LOG_SERIES = tuple(1.0 / k for k in range(23, 0, -2))
COS_SERIES = tuple((-1) ** k / math.factorial(2 * k) for k in range(12, -1, -1))
SIN_SERIES = tuple((-1) ** k / math.factorial(2 * k + 1) for k in range(12, -1, -1))
COEF = np.array((LN2_HI, LN2_LO, math.sqrt(2.0), math.pi / 2, *LOG_SERIES, *COS_SERIES,
                 *SIN_SERIES))
_TWO53 = 2.0**-53
# rejection (a truncated Gaussian) redraws a rejected vector from attempt 1, 2, … (here and in
# deepksoc.streams)
MAX_ATTEMPTS = 1000
# below this many numbers a call fills on one thread (a pool costs ~0.1 ms; deepksoc.streams too)
PARALLEL_MIN = 1 << 16


def philox(c0, c1, c2, c3, k0, k1):
    """Philox4x32-10 on uint64 arrays holding 32-bit words (broadcast): the four output words."""
    c0, c1, c2, c3, k0, k1 = (np.asarray(v, dtype=np.uint64) for v in (c0, c1, c2, c3, k0, k1))
    for _ in range(ROUNDS):
        p0, p1 = c0 * np.uint64(_MUL[0]), c2 * np.uint64(_MUL[1])
        c0, c1, c2, c3 = ((p1 >> np.uint64(32)) ^ c1 ^ k0, p1 & np.uint64(M32),
                          (p0 >> np.uint64(32)) ^ c3 ^ k1, p0 & np.uint64(M32))
        k0, k1 = (k0 + np.uint64(_WEYL[0])) & np.uint64(M32), (k1 + np.uint64(_WEYL[1])) & np.uint64(M32)
    return c0, c1, c2, c3


def _log01(x: np.ndarray) -> np.ndarray:
    """ln x for x ∈ (0, 1], as the kernel computes it."""
    bits = x.view(np.uint64)
    e = (bits >> np.uint64(52)).astype(np.int64) - 1023
    m = ((bits & np.uint64(0x000FFFFFFFFFFFFF)) | np.uint64(0x3FF0000000000000)).view(np.float64)
    big = m > COEF[2]
    m = np.where(big, m * 0.5, m)
    ed = (e + big).astype(np.float64)
    s = (m - 1.0) / (m + 1.0)
    s2 = s * s
    p = np.full_like(s, LOG_SERIES[0])
    for c in LOG_SERIES[1:]:
        p = p * s2 + c
    return ed * LN2_HI + (ed * LN2_LO + 2.0 * s * p)


def _box_muller(o0, o1, o2, o3) -> tuple[np.ndarray, np.ndarray]:
    i1 = ((o0 << np.uint64(21)) ^ (o1 >> np.uint64(11))).astype(np.int64)
    i2 = ((o2 << np.uint64(21)) ^ (o3 >> np.uint64(11))).astype(np.int64)
    u1 = (i1.astype(np.float64) + 1.0) * _TWO53
    q = i2 >> 51  # the quarter turn; its fraction in the low 51 bits
    a = (i2 & 0x7FFFFFFFFFFFF).astype(np.float64) * (4.0 * _TWO53) * COEF[3]
    a2 = a * a
    c, s = np.full_like(a, COS_SERIES[0]), np.full_like(a, SIN_SERIES[0])
    for cc, sc in zip(COS_SERIES[1:], SIN_SERIES[1:]):
        c, s = c * a2 + cc, s * a2 + sc
    s = s * a
    r = np.sqrt(-2.0 * _log01(u1))
    odd = (q & 1).astype(bool)
    x, y = np.where(odd, s, c), np.where(odd, c, s)
    sx = np.where((q + 1) & 2, -1.0, 1.0)
    sy = np.where(q & 2, -1.0, 1.0)
    return r * (x * sx), r * (y * sy)


def reference(seeds: np.ndarray, steps: np.ndarray, pairs: int, stream: int,
              attempt: int = 0) -> np.ndarray:
    """(..., 2·pairs): the vectors of ``seeds`` (uint64) at ``steps`` (broadcast together), in
    numpy: the definition the kernel is tested against, and what runs where it cannot be built."""
    seeds, steps = np.broadcast_arrays(np.asarray(seeds, dtype=np.uint64),
                                       np.asarray(steps, dtype=np.uint64))
    k0, k1 = seeds & np.uint64(M32), seeds >> np.uint64(32)
    out = np.empty((*seeds.shape, 2 * pairs))
    for q in range(pairs):
        o = philox(steps, q, stream, attempt, k0, k1)
        out[..., 2 * q], out[..., 2 * q + 1] = _box_muller(*o)
    return out


@functools.cache
def kernel():
    """The built C kernel, or None where it cannot be built (a warning says so, once); loaded
    at the first draw: importing deepksoc builds nothing."""
    lib = _native.load("philox")
    if lib is None:
        return None
    layout = (ctypes.c_int64 * 3).in_dll(lib, "philox_coef_layout")
    if tuple(layout) != (4, len(LOG_SERIES), len(COS_SERIES)):
        raise RuntimeError(f"native/philox.c expects coefficient blocks {tuple(layout)}, "
                           f"deepksoc.philox has {(4, len(LOG_SERIES), len(COS_SERIES))}")
    P, I, U = ctypes.c_void_p, ctypes.c_int64, ctypes.c_uint32
    lib.philox_grid.argtypes = [P, P, I, I, I, I, I, I, U, U, P, P]
    lib.philox_at.argtypes = [P, P, P, I, I, U, U, P, P]
    lib.philox_rows.argtypes = [P, P, I, I, I, I, I, I, I, U, P, P]
    return lib


def normals(seeds, stream: int, steps: int, dims: tuple[int, ...], *, start: int = 0,
            truncation: float | None = None, workers: int | None = None) -> torch.Tensor:
    """(steps, sum(dims), B) float64 standard normals, batch last: column b is seed b's vectors
    of steps ``start`` … ``start + steps − 1`` on ``stream``, each made of blocks of ``dims``
    numbers. With ``truncation``, a step whose vector has a block of norm beyond it takes the
    vector of its counter's attempt 1 (then 2, …) instead: the blocks are draws of N(0, I) conditioned on a
    norm ≤ truncation, and a step still depends on its own counter alone. ``seeds`` are
    integers in [0, 2⁶⁴) (checked by the caller); ``workers`` threads fill disjoint columns
    (torch's thread count by default)."""
    keys = np.array(seeds, dtype=np.uint64)
    B, width = len(keys), sum(dims)
    pairs = (width + 1) // 2
    out = np.empty((steps, 2 * pairs, B))
    lib = kernel()
    if lib is None:
        out[:] = np.moveaxis(reference(keys[None, :], np.arange(start, start + steps)[:, None],
                                       pairs, stream), -1, 1)
    else:
        _fill(lib, keys, start, steps, pairs, stream, out, workers)
    if truncation is not None:
        _truncate(lib, keys, out, dims, pairs, stream, truncation, start)
    return torch.from_numpy(out)[:, :width]


def rows(seeds, stream: int, steps: int, n_rows: int, half: int, *, start: int = 0,
         workers: int | None = None) -> torch.Tensor:
    """(steps, n_rows, B, 2·half) float64: the numbers of :func:`normals` with ``dims =
    (2·n_rows·half,)``, each seed's step cut into ``n_rows`` rows of 2·half and laid out seeds
    before a row's numbers (the particle filter's layout, made in it rather than transposed)."""
    keys = np.array(seeds, dtype=np.uint64)
    B = len(keys)
    lib = kernel()
    if lib is None:
        z = reference(keys[None, :], np.arange(start, start + steps)[:, None], n_rows * half,
                      stream)
        return torch.from_numpy(np.ascontiguousarray(
            z.reshape(steps, B, n_rows, 2 * half).transpose(0, 2, 1, 3)))
    out = np.empty((steps, n_rows, B, 2 * half))
    klo, khi = _words(keys)

    def part(b0, b1):
        lib.philox_rows(klo.ctypes.data, khi.ctypes.data, B, b0, b1, start, start + steps,
                        n_rows, half, stream, COEF.ctypes.data, out.ctypes.data)

    _in_parallel(part, B, out.size, workers)
    return torch.from_numpy(out)


def _in_parallel(part, B: int, size: int, workers: int | None) -> None:
    """``part(b0, b1)`` over disjoint ranges of the B seeds, on ``workers`` threads (torch's
    count by default) where ``size`` numbers are worth it: ctypes lets go of the GIL for a
    kernel's call, so the ranges run in parallel."""
    workers = min(workers or torch.get_num_threads(), B) if size >= PARALLEL_MIN else 1
    edges = np.linspace(0, B, workers + 1).astype(np.int64)
    if workers == 1:
        part(0, B)
        return
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(lambda i: part(int(edges[i]), int(edges[i + 1])), range(workers)))


def uniforms(seeds, stream: int, steps: int, *, start: int = 0) -> np.ndarray:
    """(B, steps) uniforms on [0, 1): seed b's of steps ``start`` … on ``stream``, the top 53
    bits of the first two words of counter (t, 0, stream, 0) (a few per seed and step: numpy)."""
    keys = np.array(seeds, dtype=np.uint64)
    o0, o1, _, _ = philox(np.arange(start, start + steps)[None, :], 0, stream, 0,
                          (keys & np.uint64(M32))[:, None], (keys >> np.uint64(32))[:, None])
    return ((o0 << np.uint64(21)) ^ (o1 >> np.uint64(11))).astype(np.float64) * _TWO53


def _words(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return ((keys & np.uint64(M32)).astype(np.uint32), (keys >> np.uint64(32)).astype(np.uint32))


def _fill(lib, keys, start, steps, pairs, stream, out, workers) -> None:
    klo, khi = _words(keys)

    def part(b0, b1):
        lib.philox_grid(klo.ctypes.data, khi.ctypes.data, len(keys), b0, b1, start,
                        start + steps, pairs, stream, 0, COEF.ctypes.data, out.ctypes.data)

    _in_parallel(part, len(keys), out.size, workers)


def _truncate(lib, keys, out, dims, pairs, stream, truncation, start) -> None:
    limit = truncation * truncation
    edges = np.cumsum((0, *dims))

    def too_far(z):  # z (..., numbers): where a block of the vector lies beyond the bound
        return np.logical_or.reduce([np.einsum("...i,...i->...", z[..., lo:hi], z[..., lo:hi]) > limit
                                     for lo, hi in zip(edges[:-1], edges[1:])])

    t, b = np.nonzero(too_far(out.transpose(0, 2, 1)))  # the (step, seed) pairs to redraw
    for attempt in range(1, MAX_ATTEMPTS):
        if t.size == 0:
            return
        redrawn = _at(lib, keys[b], t + start, pairs, stream, attempt)  # (n, 2·pairs)
        far = too_far(redrawn)
        out[t[~far], :, b[~far]] = redrawn[~far]
        t, b = t[far], b[far]
    raise ConfigError(f"noise truncation {truncation} rejects almost every draw")


def _at(lib, keys, t, pairs, stream, attempt) -> np.ndarray:
    if lib is None:
        return reference(keys, t, pairs, stream, attempt)
    klo, khi = _words(keys)
    t = np.ascontiguousarray(t, dtype=np.int64)
    out = np.empty((t.size, 2 * pairs))
    lib.philox_at(klo.ctypes.data, khi.ctypes.data, t.ctypes.data, t.size, pairs, stream,
                  attempt, COEF.ctypes.data, out.ctypes.data)
    return out
