"""A bootstrap particle filter: the posterior yardstick beside the policy's filter.

Given a closed loop's inputs u_k and measurements y_k, M particles per seed approximate the
predictive posterior p(x_k | y_0 … y_{k−1}), the density whose mean and covariance the eKF's
and UKF's (x_{k|k−1}, Σ_{k|k−1}) approximate. Per step: the particles' mean and covariance are
recorded; each particle is weighted by N(y_k; h(X, u_k), Σv(X, u_k)); systematic resampling (one
uniform per seed and step) draws M equally weighted particles; each is moved by
f(X, u_k) + w, w ~ N(0, Σw). All seeds × particles step as one batch, stored coordinate by
coordinate (n, B, M) so that every operation runs along the particles; the whole step (weigh,
normalise, resample, propagate, the new moments) is one function that ``torch.compile`` fuses.

The model is the Gaussian one of :class:`~deepksoc.systems.base.System`; closed loops drawn
with ``eval.truncation`` have truncated noise the particle filter does not know of (a small
bias at the usual bounds). With M particles the Monte Carlo error of the mean is O(1/√M).
"""

from __future__ import annotations

import copy
import functools
import weakref

import torch
from torch import Tensor

from deepksoc import _linalg, checks, compiling, philox
from deepksoc.compiling import CompileMode
from deepksoc.errors import ConfigError
from deepksoc.streams import Stream, check_seeds
from deepksoc.systems.base import System

# The particle filter's draws are streams of their own (process noise, resampling offsets):
# the plant's streams would be the very numbers the closed loop drew.
STREAMS = (Stream.PF_PROCESS, Stream.PF_RESAMPLE)
# ... and the particle filter that feeds a closed loop's policy (filter=pf) two more, so that the
# yardstick beside it is an independent run.
LOOP_STREAMS = (Stream.PF_LOOP_PROCESS, Stream.PF_LOOP_RESAMPLE)
# Process-noise draws are made this many steps at a time per seed (memory ~ B·M·n·8 bytes each).
_BLOCK_BYTES = 64 * 2**20
# Under compile='auto' the fused step is compiled from this many particle-steps on: on this
# build machine's two cores the eager step runs ~10⁷ of them per second, the compiled one 2·10⁷,
# and compiling it takes ~6 s (docs/speed.md).
AUTO_COMPILE_MIN_WORK = 2 * 10**8

_STEPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def systematic_resample(weights: Tensor, offsets: Tensor) -> Tensor:
    """Indices (B, M) of systematic resampling: weights (B, M) normalised, offsets (B,) in [0, 1).

    Particle j is kept as many times as the grid (i + offset)/M falls into its slice of the
    cumulative weights: every particle with weight ≥ 1/M survives; the variance is the lowest
    of the common schemes (Douc, Cappé & Moulines 2005).

    Index i is the number of slices ending before grid point i, and slice j ends before the
    points from c_j = ⌊M·cum_j − offset⌋ + 1 on: a histogram of the c_j, summed, gives every
    index in two passes over the particles (a search per grid point, ``searchsorted``, was a
    third of the particle filter's time and does not fuse). The last slice ends at 1, beyond
    the grid, whatever the rounding of the cumulative sum.
    """
    B, M = weights.shape
    cum = torch.cumsum(weights, -1)[:, :-1]
    first_after = (torch.floor(M * cum - offsets[:, None]).long() + 1).clamp(0, M)
    ends = torch.zeros(B, M + 1, dtype=torch.long).scatter_add_(
        1, first_after, torch.ones_like(first_after))
    return torch.cumsum(ends[:, :M], -1)


class _Draws:
    """The seeds' draws a run's beliefs share: step k's process noise (n, B, M) and resampling
    offsets (B,), drawn a block of steps at a time (:mod:`deepksoc.philox`: counter-based, so a
    step's numbers depend on (seed, stream, step) alone — not on the block, the seeds beside
    it or which belief asks). Seed b's initial particles are its process stream's step 0, step
    k's noise its step k + 1: n rows of M numbers, row i the pairs i·⌈M/2⌉ …; its offsets the
    resampling stream's uniforms."""

    def __init__(self, seeds, streams: tuple[Stream, Stream], M: int, n: int, horizon: int,
                 dtype):
        self.seeds, (self.process, self.resample) = seeds, streams
        self.M, self.n, self.horizon, self.dtype = M, n, horizon, dtype
        self.half = -(-M // 2)  # a row of particles is ⌈M/2⌉ pairs: every row starts one
        self.block = max(1, _BLOCK_BYTES // (max(1, len(seeds)) * n * 2 * self.half * 8))
        self.drawn = -1  # the block held

    def _rows(self, start: int, steps: int) -> Tensor:
        """(steps, n, B, M): the process stream's steps start … as rows of particles."""
        z = philox.rows(self.seeds, self.process, steps, self.n, self.half, start=start)
        return z[..., :self.M].contiguous().to(self.dtype)

    def initial(self) -> Tensor:
        """The initial particles' standard draws (B, M, n)."""
        return self._rows(0, 1)[0].permute(1, 2, 0)

    def at(self, k: int) -> tuple[Tensor, Tensor]:
        """Step k's draws; the block that holds k is drawn where it is not the one held (any
        block, any number of times: the same numbers)."""
        block = k // self.block
        if block != self.drawn:
            self.drawn, first = block, block * self.block
            todo = max(1, min(self.block, self.horizon - first))
            # laid out (steps, n, B, M), the order the particles are stored in (a step reading
            # them seed-major, (B, M, n), was 1.7× slower)
            self.w = self._rows(first + 1, todo)
            self.offsets = torch.from_numpy(
                philox.uniforms(self.seeds, self.resample, todo, start=first)).to(self.dtype)
        t = k % self.block
        return self.w[t], self.offsets[:, t]


class ParticleFilter:
    """The bootstrap filter of the module docstring, stepped one measurement at a time: the
    belief that :class:`deepksoc.filters.PF` carries through a closed loop (``filter=pf``) and
    that the yardstick (:func:`bootstrap`) runs beside the policy's filter.

    A belief is a value: :meth:`update`, :meth:`predict` and :meth:`step` return the next one
    and leave this one as it was. The beliefs of one run share their seeds' draw streams: the
    belief of step k always reads step k's draws.

    Args:
        particles: M per seed (an integer >= 2; ``key`` names the setting in errors).
        seeds: B integers in [0, 2⁶⁴): seed s draws from its own two streams of ``streams``
            (:mod:`deepksoc.philox`'s C kernel, filled in parallel on torch's thread count),
            so a seed's numbers depend on neither the other seeds nor the horizon.
        streams: the (process noise, resampling) streams: :data:`STREAMS` for the yardstick,
            :data:`LOOP_STREAMS` for the filter that feeds a policy.
        horizon: the number of steps it will be stepped (its draws come in blocks).
        mean0, cov0: the prior of x_0, (B, n) and (B, n, n).
        compile: fuse :meth:`step` with ``torch.compile`` (True, False, or 'auto': from
            :data:`AUTO_COMPILE_MIN_WORK` particle-steps on). The compiled step draws the same
            numbers and computes the same quantities; it rounds differently (sums in another
            order), and a resampling index can differ where a grid point falls within rounding
            of a slice's end.
    """

    def __init__(self, system: System, *, particles: int, seeds, horizon: int, mean0: Tensor,
                 cov0: Tensor, streams: tuple[Stream, Stream] = STREAMS,
                 key: str = "eval.particles",
                 compile: CompileMode = False):
        checks.integer(key, particles, minimum=2)
        self.system, self.M, self.horizon = system, particles, horizon
        seeds = check_seeds(seeds)
        B, n = len(seeds), system.state_dim
        checks.shape("mean0", mean0, (B, n))
        checks.shape("cov0", cov0, (B, n, n))
        self._draws = _Draws(seeds, streams, particles, n, horizon, system.dtype)
        self._noise = _NoiseFactors(system)
        z0 = self._draws.initial()
        X = mean0[:, None] + z0 @ torch.linalg.cholesky(cov0).transpose(-1, -2)  # (B, M, n)
        self.X = X.permute(2, 0, 1).contiguous()  # (n, B, M)
        self.k = 0
        self._moments: tuple[Tensor, Tensor] | None = None
        compiling.check_mode(compile, "compile")
        self._compile = compile
        self._compiled = (compile is True
                          or (compile == "auto" and B * particles * horizon >= AUTO_COMPILE_MIN_WORK))

    def _next(self, X: Tensor, k: int, moments=None) -> ParticleFilter:
        """The belief of particles X at step k (this one's settings and draw streams)."""
        out = copy.copy(self)
        out.X, out.k, out._moments = X, k, moments
        return out

    def moments(self) -> tuple[Tensor, Tensor]:
        """The particles' mean (B, n) and covariance (B, n, n): those of p(x_k | y_0 … y_{k−1})."""
        if self._moments is None:
            self._moments = particle_moments(self.X)
        return self._moments

    def innovation(self, u: Tensor) -> tuple[Tensor, Tensor]:
        """The predicted measurement's mean ŷ (B, p) and covariance S (B, p, p) under the
        particles (with the mean Σv), for the innovation metrics."""
        u_rep = per_particle(torch.nan_to_num(u), self.M)
        return _innovation(self.system, self.X, u_rep, _predicted(self.system, self.X, u_rep))

    def update(self, u: Tensor, y: Tensor) -> tuple[ParticleFilter, Tensor]:
        """Weigh by y_k (B, p) under u_k (B, m) and resample systematically; seeds whose u or y
        is not finite are left unweighted. Returns the belief after the update (still of step
        k: its prediction reads step k's noise) and x_{k|k} (B, n), the weighted mean."""
        _, offsets = self._draws.at(self.k)
        X, mean_filt = _weigh_and_resample(self.system, self._noise, self.X, u, y, offsets)
        return self._next(X, self.k), mean_filt

    def predict(self, u: Tensor) -> ParticleFilter:
        """The belief of step k + 1: every particle moved with u_k (B, m), f(X, u_k) + w,
        w ~ N(0, Σw)."""
        w, _ = self._draws.at(self.k)
        return self._next(_propagate(self.system, self._noise, self.X,
                                     per_particle(torch.nan_to_num(u), self.M), w), self.k + 1)

    def step(self, u: Tensor, y: Tensor, innovation: bool = True):
        """:meth:`innovation` (if asked), :meth:`update` and :meth:`predict` as one fused step,
        the new particles' :meth:`moments` computed with them. Returns the belief of step k + 1,
        x_{k|k} (B, n) and (ŷ_k, S_k) (None without ``innovation``); the same draws and results
        as the three calls (bit for bit when not compiled)."""
        w, offsets = self._draws.at(self.k)
        args = (self.X, u, y, w, offsets)
        if self._compiled:
            try:
                out = _fused_step(self.system, self._noise, innovation, True)(*args)
            except Exception as exc:  # noqa: BLE001 - compiler failures come in many types
                compiling.fall_back(exc, self._compile, "stepping the particle filter eagerly")
                self._compiled = False
        if not self._compiled:
            out = _fused_step(self.system, self._noise, innovation, False)(*args)
        mean_filt, X, mean, cov, *innov = out
        return self._next(X, self.k + 1, (mean, cov)), mean_filt, \
            (tuple(innov) if innovation else None)


class _NoiseFactors:
    """Σw's and Σv's Cholesky factors as Python numbers (constants of the compiled step; the
    zeros of a diagonal factor cost nothing)."""

    def __init__(self, system: System):
        lw, lv = (torch.linalg.cholesky(c) for c in (system.process_cov, system.measurement_cov))
        self.lw = [[float(v) for v in row] for row in lw]
        self.lv = [[float(v) for v in row] for row in lv]


def per_particle(u: Tensor, M: int) -> Tensor:
    """u (B, m) repeated for each of M particles: (B·M, m)."""
    B, m = u.shape
    return u[:, None].expand(B, M, m).reshape(B * M, m)


def particle_moments(X: Tensor) -> tuple[Tensor, Tensor]:
    """Mean (B, n) and covariance (B, n, n) of particles X (n, B, M)."""
    n, _, M = X.shape
    mean = X.mean(-1)
    d = [X[i] - mean[i, :, None] for i in range(n)]
    entries = {(i, j): (d[i] * d[j]).sum(-1) / (M - 1) for i in range(n) for j in range(i + 1)}
    cov = torch.stack([torch.stack([entries[max(i, j), min(i, j)] for j in range(n)], -1)
                       for i in range(n)], -2)
    return mean.T, cov


def _particle_rows(X: Tensor) -> list[Tensor]:
    """X (n, B, M) as n coordinates of the B·M particles, what systems' ``f_rows`` take."""
    return [X[i].reshape(-1) for i in range(X.shape[0])]


def _predicted(system: System, X: Tensor, u_rep: Tensor) -> list[Tensor]:
    """h of every particle, coordinate by coordinate: p tensors (B, M)."""
    _, B, M = X.shape
    return [r.reshape(B, M) for r in system.h_rows(_particle_rows(X), u_rep)]


def _noise_cov_entries(system: System, X: Tensor, u_rep: Tensor):
    """Σv(X, u) at every particle as entries [[(B, M)]] (only for state-dependent noise)."""
    _, B, M = X.shape
    x = torch.stack(_particle_rows(X), -1)
    S = system.measurement_cov_at(x, u_rep)
    p = S.shape[-1]
    return [[S[:, i, j].reshape(B, M) for j in range(p)] for i in range(p)]


def _innovation(system: System, X: Tensor, u_rep: Tensor, pred: list[Tensor], entries=None):
    """(ŷ (B, p), S (B, p, p)) of the particles' predicted measurements, with the mean Σv
    (``entries``: Σv at the particles, where the caller has them)."""
    M, p = X.shape[-1], len(pred)
    y_hat = [r.mean(-1) for r in pred]
    d = [r - m[:, None] for r, m in zip(pred, y_hat)]
    spread = torch.stack([torch.stack([(d[i] * d[j]).sum(-1) / (M - 1) for j in range(p)], -1)
                          for i in range(p)], -2)
    if system.state_dependent_noise:
        entries = _noise_cov_entries(system, X, u_rep) if entries is None else entries
        noise = torch.stack([torch.stack([e.mean(-1) for e in row], -1) for row in entries], -2)
    else:
        noise = system.measurement_cov.expand(X.shape[1], p, p)
    return torch.stack(y_hat, -1), spread + noise


def _log_likelihood(system: System, noise: _NoiseFactors, X: Tensor, u_rep: Tensor,
                    resid: list[Tensor], entries=None) -> Tensor:
    """log N(resid; 0, Σv) per particle (B, M) up to a constant, resid as p tensors (B, M)
    (``entries``: Σv at the particles, where the caller has them)."""
    if system.state_dependent_noise:
        if entries is None:
            entries = _noise_cov_entries(system, X, u_rep)
        low = _linalg.SCALAR.cholesky(entries)
        log_det = _linalg.ordered_sum(torch.log(low[i, i]) for i in range(len(resid)))
    else:  # one factor for all; its log-determinant cancels
        low, log_det = {(i, j): v for i, row in enumerate(noise.lv)
                        for j, v in enumerate(row) if j <= i}, None
    z = []
    for i, r in enumerate(resid):  # forward substitution: z = L⁻¹ resid
        for k in range(i):
            if not isinstance(low[i, k], float) or low[i, k] != 0.0:
                r = r - low[i, k] * z[k]
        z.append(r / low[i, i])
    quad = -0.5 * _linalg.ordered_sum(zi * zi for zi in z)
    return quad if log_det is None else quad - log_det


def _weigh_and_resample(system: System, noise: _NoiseFactors, X: Tensor, u: Tensor, y: Tensor,
                        offsets: Tensor, pred: list[Tensor] | None = None, entries=None):
    """The update with y_k: (resampled X (n, B, M), x_{k|k} (B, n)); seeds whose u or y is not
    finite are left unweighted. ``pred``, ``entries``: h and Σv at the particles, where the
    caller has them."""
    n, _, M = X.shape
    ok = torch.isfinite(u).all(-1) & torch.isfinite(y).all(-1)
    u_rep = per_particle(torch.nan_to_num(u), M)
    if pred is None:
        pred = _predicted(system, X, u_rep)
    y = torch.nan_to_num(y)
    resid = [y[:, i, None] - r for i, r in enumerate(pred)]
    logw = _log_likelihood(system, noise, X, u_rep, resid, entries)
    weights = torch.softmax(torch.where(ok[:, None], logw, torch.zeros_like(logw)), -1)
    mean_filt = torch.stack([(weights * X[i]).sum(-1) for i in range(n)], -1)
    idx = systematic_resample(weights, offsets)
    return torch.gather(X, 2, idx.expand(n, *idx.shape)), mean_filt


def _propagate(system: System, noise: _NoiseFactors, X: Tensor, u_rep: Tensor, w: Tensor) -> Tensor:
    """f(X, u) + Lw·w for particles X (n, B, M) and standard normals w (n, B, M)."""
    n, B, M = X.shape
    moved = system.f_rows(_particle_rows(X), u_rep)
    out = []
    for i in range(n):
        row = moved[i].reshape(B, M)
        for k, factor in enumerate(noise.lw[i]):
            if factor != 0.0:
                row = row + factor * w[k]
        out.append(row)
    return torch.stack(out, 0)


def _step(system: System, noise: _NoiseFactors, innovation: bool, X: Tensor, u: Tensor,
          y: Tensor, w: Tensor, offsets: Tensor):
    """One whole step: (x_{k|k}, X_{k+1}, its mean, its covariance[, ŷ_k, S_k])."""
    M = X.shape[-1]
    u_rep = per_particle(torch.nan_to_num(u), M)
    pred = _predicted(system, X, u_rep)
    # Σv at the particles, once for the innovation and the weights
    entries = _noise_cov_entries(system, X, u_rep) if system.state_dependent_noise else None
    extra = _innovation(system, X, u_rep, pred, entries) if innovation else ()
    resampled, mean_filt = _weigh_and_resample(system, noise, X, u, y, offsets, pred, entries)
    X_next = _propagate(system, noise, resampled, u_rep, w)
    return (mean_filt, X_next, *particle_moments(X_next), *extra)


def _fused_step(system: System, noise: _NoiseFactors, innovation: bool, compiled: bool):
    """:func:`_step` bound to (system, its noise factors), compiled or eager, kept per system."""
    per_system = _STEPS.setdefault(system, {})
    key = (innovation, compiled)
    if key not in per_system:
        fn = functools.partial(_step, system, noise, innovation)
        if compiled:
            compiling.raise_recompile_limit()
            fn = torch.compile(fn, fullgraph=True, dynamic=False,
                               options=compiling.PARALLEL_OPTIONS)
        per_system[key] = fn
    return per_system[key]


def bootstrap(system: System, u: Tensor, y: Tensor, *, particles: int, seeds,
              mean0: Tensor | None = None, cov0: Tensor | None = None,
              progress: bool = False, compile: CompileMode = "auto") -> tuple[Tensor, Tensor]:
    """The particle filter's predictive moments along recorded inputs and measurements.

    Args:
        u: inputs (B, N, m); y: measurements (B, N, p). Steps where a seed's y or u is not
            finite (a diverged closed loop) leave its particles unweighted.
        particles: M per seed.
        seeds: B integers, as for :class:`ParticleFilter`.
        mean0, cov0: the prior of x_0, (B, n) and (B, n, n); the system's by default.
        compile: the fused step compiled (:class:`ParticleFilter`).
    Returns:
        mean (B, N, n) and cov (B, N, n, n) of p(x_k | y_0 … y_{k−1}), k = 0 … N−1.
    """
    n, m, p, dtype = system.state_dim, system.input_dim, system.output_dim, system.dtype
    checks.shape("u", u, (None, None, m))
    B, N = u.shape[:2]
    checks.shape("y", y, (B, N, p))
    seeds = [int(s) for s in seeds]
    if len(seeds) != B:
        raise ConfigError(f"pf: {len(seeds)} seeds for {B} trajectories")
    filt = ParticleFilter(
        system, particles=particles, seeds=seeds, horizon=N,
        mean0=system.initial_mean.expand(B, n) if mean0 is None else mean0,
        cov0=system.initial_cov.expand(B, n, n) if cov0 is None else cov0, compile=compile)
    means = torch.empty(B, N, n, dtype=dtype)
    covs = torch.empty(B, N, n, n, dtype=dtype)
    steps = range(N)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="particle filter", unit="step", leave=False)
    for k in steps:
        means[:, k], covs[:, k] = filt.moments()
        filt = filt.step(u[:, k], y[:, k], innovation=False)[0]
    return means, covs
