"""The closed loops' counter-based draws (deepksoc.streams): a seed's numbers are a function of
(seed, stream, step) alone — not of the batch, the order of the seeds, the horizon or the
thread count — and distinct seeds, steps and streams are independent in tests that fail on
draws that are not."""

import numpy as np
import pytest
import torch
from scipy import stats

from deepksoc import pf, simulate, streams, systems, threads
from deepksoc.errors import ConfigError
from deepksoc.pipeline import cache
from deepksoc.streams import Stream


def _philox(seed, stream, attempt=0):
    """The stream as the module documents it, made directly: Philox keyed by the seed in the
    low 64 bits, the stream and the attempt above."""
    return np.random.Generator(np.random.Philox(key=seed | (int(stream) << 64) | (attempt << 96)))


def test_a_seeds_stream_is_philox_keyed_by_seed_and_stream_read_in_step_order():
    z = streams.normals([0, 2**64 - 1, 12345], Stream.PF_RESAMPLE, 50, (2, 1))
    for b, s in enumerate([0, 2**64 - 1, 12345]):
        assert np.array_equal(z[b], _philox(s, Stream.PF_RESAMPLE).standard_normal((50, 3)))


@pytest.mark.parametrize("name", ["paper", "light_dark", "unknown_gain"])
@pytest.mark.parametrize("truncation", [None, 2.0])
def test_seed_noise_is_the_same_at_any_batch_order_horizon_and_thread_count(name, truncation):
    """Bit for bit: the same code computes each seed's numbers whatever surrounds it."""
    system = systems.build(name)
    seeds = list(range(40))
    with threads.using(1):
        one = simulate.seed_noise(system, seeds, 30, truncation=truncation, x0="prior")
    with threads.using(2):  # the seeds filled in parallel
        two = simulate.seed_noise(system, seeds, 30, truncation=truncation, x0="prior")
    for a in ("x0", "w", "v"):
        assert torch.equal(getattr(one, a), getattr(two, a))
    picked = [31, 4, 17]  # another batch, another order, a shorter horizon
    alone = simulate.seed_noise(system, picked, 12, truncation=truncation, x0="prior")
    for b, s in enumerate(picked):
        assert torch.equal(alone.x0[b], one.x0[s])
        assert torch.equal(alone.w[..., b], one.w[:12, :, s])
        assert torch.equal(alone.v[..., b], one.v[:12, :, s])
    assert alone.seeds == tuple(picked)


def test_truncation_redraws_a_rejected_vector_from_the_next_attempt_of_its_stream():
    """Every block within the bound; a vector with a block beyond it replaced, in step order,
    by attempt 1's vectors (then 2's): reconstructed here from the generators themselves."""
    t, steps, seed = 1.5, 200, 9
    z = streams.normals([seed], Stream.PLANT, steps, (2, 1), truncation=t)[0]
    assert (np.linalg.norm(z[:, :2], axis=1) <= t).all() and (np.abs(z[:, 2]) <= t).all()
    want = _philox(seed, Stream.PLANT).standard_normal((steps, 3))
    attempt = 0
    while True:
        far = (np.linalg.norm(want[:, :2], axis=1) > t) | (np.abs(want[:, 2]) > t)
        reject = np.flatnonzero(far)
        if reject.size == 0:
            break
        attempt += 1
        want[reject] = _philox(seed, Stream.PLANT, attempt).standard_normal((reject.size, 3))
    assert attempt >= 2  # the bound rejects much of the first draws: more than one round
    assert np.array_equal(z, want)


def _z_scores(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """√n · the correlation of each row of x with the same row of y: N(0, 1) per row where they
    are independent normals."""
    x = x - x.mean(1, keepdims=True)
    y = y - y.mean(1, keepdims=True)
    r = (x * y).sum(1) / np.sqrt((x * x).sum(1) * (y * y).sum(1))
    return r * np.sqrt(x.shape[1])


def _independent(z: np.ndarray) -> bool:
    """The χ² test of the summed squared z-scores at level 1e-6 (two-sided), and no single one
    beyond 5.5."""
    chi2 = float((z**2).sum())
    p = 2 * min(stats.chi2.cdf(chi2, z.size), stats.chi2.sf(chi2, z.size))
    return p > 1e-6 and float(np.abs(z).max()) < 5.5


def test_distinct_seeds_steps_and_streams_are_independent_standard_normals():
    seeds, steps = 400, 500
    plant = streams.normals(range(seeds), Stream.PLANT, steps, (1, 1))
    w, v = plant[..., 0], plant[..., 1]  # a step's two numbers, neighbours in one stream
    other = streams.normals(range(seeds), Stream.PF_PROCESS, steps, (1,))[..., 0]
    # the marginal: standard normal (Kolmogorov–Smirnov over all 2·10⁵ draws)
    assert stats.kstest(w.ravel(), "norm").pvalue > 1e-6
    assert stats.kstest(v.ravel(), "norm").pvalue > 1e-6
    # neighbouring seeds (seed s's steps against seed s+1's), steps (lag 1 within a seed),
    # a step's numbers, two streams of one seed, and seeds at the same step (across the batch)
    assert _independent(_z_scores(w[:-1], w[1:]))
    assert _independent(_z_scores(w[:, :-1], w[:, 1:]))
    assert _independent(_z_scores(w, v))
    assert _independent(_z_scores(w, other))
    assert _independent(_z_scores(w[:-1].T, w[1:].T))
    # the test can fail: draws that share a little of their neighbour's are caught
    rng = np.random.default_rng(0)
    shared = rng.standard_normal((seeds, steps))
    shared[1:] = 0.98 * shared[1:] + 0.2 * shared[:-1]
    assert not _independent(_z_scores(shared[:-1], shared[1:]))
    lagged = rng.standard_normal((seeds, steps))
    lagged[:, 1:] += 0.2 * lagged[:, :-1]
    assert not _independent(_z_scores(lagged[:, :-1], lagged[:, 1:]))


def test_the_particle_filters_draws_do_not_depend_on_the_seeds_beside_it(paper):
    """Its blocks of steps are sized by the batch; each seed's two streams are read in step
    order whatever the block, so a seed's initial particles, process noise and resampling
    offsets are the same alone and beside 300 others."""
    T, M, n = 6, 40, paper.state_dim

    def draws(seeds, steps_a_block):
        belief = pf.ParticleFilter(paper, particles=M, seeds=seeds, horizon=T,
                                   mean0=paper.initial_mean.expand(len(seeds), n),
                                   cov0=paper.initial_cov.expand(len(seeds), n, n))
        belief._draws.block = steps_a_block
        steps = [belief._draws.at(k) for k in range(T)]
        return belief.X, torch.stack([w for w, _ in steps]), torch.stack([o for _, o in steps])

    X, w, offsets = draws(list(range(301)), 2)
    X1, w1, offsets1 = draws([300], T)
    assert torch.equal(w1[:, :, 0], w[:, :, 300])
    # the initial particles: the same draws, moved by a batched Cholesky factor (rounding)
    torch.testing.assert_close(X1[:, 0], X[:, 300], rtol=1e-13, atol=1e-13)
    assert torch.equal(offsets1[:, 0], offsets[:, 300])
    assert ((0 <= offsets) & (offsets < 1)).all()


@pytest.mark.parametrize("seeds", [[-1], [2**64], [1.5], [True]])
def test_a_seed_that_is_no_key_is_refused_by_position(seeds):
    with pytest.raises(ConfigError, match=r"seeds\[0\].*integer in \[0, 2\*\*64\)"):
        streams.normals(seeds, Stream.PLANT, 3, (1,))


def test_a_file_without_a_draws_record_was_made_with_draws_1():
    assert streams.draws_of({}) == 1 and streams.draws_of({streams.META_KEY: 2}) == 2


def test_every_cache_key_changes_with_the_draws(monkeypatch):
    """A result of other draws is recomputed, never reused: the version is in every key."""
    before = cache.key("evaluation", {"n_seeds": 3})
    monkeypatch.setitem(cache.VERSIONS, "draws", streams.DRAWS + 1)
    assert cache.key("evaluation", {"n_seeds": 3}) != before
