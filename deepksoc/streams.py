"""Counter-based random streams: what seed s draws on stream k depends on (s, k) alone.

Every (seed, stream) keys its own counter-based generator, so that streams are independent by
construction and need no state passed between them: a step's numbers are the same whatever
the horizon, the seeds beside it in the batch, or the threads that fill it. Every stream draws
from :mod:`deepksoc.philox` — Philox4x32-10 keyed by the seed, its counter (step, pair, stream,
attempt), normals by Box–Muller in IEEE arithmetic alone, filled by a C kernel many seeds at a
time — so the draws are the same on every machine.

:data:`DRAWS` is the version of the draws every closed loop is run on; files that depend on
them record it (``noise_draws``), and one that records none was made with draws 1.
:func:`plant_normals` draws the plant's numbers of version 2 (numpy's Philox, :func:`normals`)
or 3, so the plant noise of a file of draws 2 can be remade.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from enum import IntEnum

import numpy as np
import torch

from deepksoc import philox
from deepksoc.errors import ConfigError

# 1: torch's Mersenne Twister, one generator per seed (x0, then every w, then every v): files
#    made before 2026-12-24, which record no version.
# 2: numpy's Philox per (seed, stream) for every stream (:func:`normals`), to 2026-12-25.
# 3: every stream from deepksoc.philox (the plant's draw 4–5× faster at 10⁵ seeds, the
#    particle filter's 3×).
DRAWS = 3
PLANT_DRAWS = (2, 3)  # the versions plant_normals can draw
META_KEY = "noise_draws"
_SEED_LIMIT = 2**64


class Stream(IntEnum):
    """The streams a seed draws from, one per use, so that no two uses share a number."""

    PLANT = 1  # a closed loop's plant: the true x0's standard draws, then (w_k, v_k) per step
    PF_PROCESS = 3  # the particle filter beside the policy's filter (the yardstick)
    PF_RESAMPLE = 4
    PF_LOOP_PROCESS = 5  # the particle filter that feeds the policy (filter=pf)
    PF_LOOP_RESAMPLE = 6


def draws_of(meta: dict) -> int:
    """The version of the draws a file's metadata says it was made with (1 where it says none)."""
    return int(meta.get(META_KEY, 1))


def check_seeds(seeds, key: str = "seeds") -> tuple[int, ...]:
    """Seeds as integers in [0, 2⁶⁴) (a Philox key's half), ConfigError naming the first that
    is not."""
    seeds = tuple(seeds)
    if all(type(s) is int for s in seeds) and (
            0 <= min(seeds, default=0) and max(seeds, default=0) < _SEED_LIMIT):
        return seeds  # the common case at C speed (10⁵ seeds: ~5 ms; the loop below ~80 ms)
    out = []
    for i, s in enumerate(seeds):
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or not 0 <= int(s) < _SEED_LIMIT:
            raise ConfigError(f"{key}[{i}] = {s!r}: a seed is an integer in [0, 2**64)")
        out.append(int(s))
    return tuple(out)


def _key(seed: int, stream: int, attempt: int) -> int:
    # 128 bits: the seed in the low 64, the stream and the attempt above it
    return seed | (int(stream) << 64) | (attempt << 96)


_LOCAL = threading.local()


def _generator(seed: int, stream: int, attempt: int) -> np.random.Generator:
    """This thread's generator set to the start of (seed, stream, attempt): setting a state is
    ~5× cheaper than making a generator, which matters at 10⁵ seeds."""
    gen = getattr(_LOCAL, "generator", None)
    if gen is None:
        gen = _LOCAL.generator = np.random.Generator(np.random.Philox(key=0))
        _LOCAL.state = gen.bit_generator.state
    state = _LOCAL.state
    key = _key(seed, stream, attempt)
    state["state"]["key"][:] = (key & (_SEED_LIMIT - 1), key >> 64)
    state["state"]["counter"][:] = 0
    state["buffer_pos"], state["has_uint32"] = 4, 0  # nothing buffered: the stream's start
    gen.bit_generator.state = state
    return gen


def _for_each_seed(n_seeds: int, size: int, fill) -> None:
    """``fill(i)`` for every seed index, on torch's thread count where the work is worth it."""
    workers = min(torch.get_num_threads(), n_seeds)
    if workers > 1 and size >= philox.PARALLEL_MIN:
        chunks = np.array_split(np.arange(n_seeds), workers)
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(lambda idx: [fill(int(i)) for i in idx], chunks))
    else:
        for i in range(n_seeds):
            fill(i)


def normals(seeds, stream: Stream, steps: int, dims: tuple[int, ...], *,
            truncation: float | None = None) -> np.ndarray:
    """(B, steps, sum(dims)) standard normals: row b is seed b's first ``steps`` vectors of
    ``stream``, each made of blocks of ``dims`` numbers. With ``truncation``, a vector with a
    block whose norm exceeds it is replaced by the next vector of the stream's attempt 1 (then
    2, …) in step order, so that a step still depends on the steps up to it alone: the blocks
    are draws of N(0, I) conditioned on their norm ≤ truncation, independent of each other."""
    seeds = check_seeds(seeds)
    out = np.empty((len(seeds), steps, sum(dims)))
    edges = np.cumsum((0, *dims))
    limit = None if truncation is None else truncation * truncation

    def rejected(z: np.ndarray) -> np.ndarray:
        far = np.zeros(len(z), dtype=bool)
        for lo, hi in zip(edges[:-1], edges[1:]):
            far |= np.einsum("ij,ij->i", z[:, lo:hi], z[:, lo:hi]) > limit
        return np.flatnonzero(far)

    def fill(i: int) -> None:
        z = out[i]
        _generator(seeds[i], stream, 0).standard_normal(out=z)
        if limit is None:
            return
        for attempt in range(1, philox.MAX_ATTEMPTS):
            reject = rejected(z)
            if reject.size == 0:
                return
            z[reject] = _generator(seeds[i], stream, attempt).standard_normal((reject.size, z.shape[1]))
        raise ConfigError(f"noise truncation {truncation} rejects almost every draw")

    _for_each_seed(len(seeds), out.size, fill)
    return out


def plant_normals(seeds, steps: int, dims: tuple[int, ...], *, truncation: float | None,
                  draws: int = DRAWS) -> torch.Tensor:
    """(steps, sum(dims), B) float64: the plant stream's first ``steps`` vectors of each seed,
    batch last, as draws version ``draws`` made them (:func:`normals` for 2, :mod:`deepksoc.philox`
    for 3); ``truncation`` as :func:`normals` says. ConfigError for another version or a seed
    that is no key."""
    seeds = check_seeds(seeds)
    if draws == 2:
        z = normals(seeds, Stream.PLANT, steps, dims, truncation=truncation)
        return torch.from_numpy(z).permute(1, 2, 0)
    if draws == 3:
        return philox.normals(seeds, Stream.PLANT, steps, dims, truncation=truncation)
    raise ConfigError(f"noise draws {draws!r}: the plant's numbers can be drawn as versions "
                      f"{list(PLANT_DRAWS)} (version 1, torch's generator, is not kept)")
