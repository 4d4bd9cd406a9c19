"""The closed loops' counter-based draws (deepksoc.streams, deepksoc.philox): a seed's numbers
are a function of (seed, stream, step) alone — not of the batch, the order of the seeds, the
horizon or the thread count — and distinct seeds, steps and streams are independent in tests
that fail on draws that are not."""

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import stats

from deepksoc import _native, pf, philox, simulate, streams, systems, threads
from deepksoc.errors import ConfigError
from deepksoc.pipeline import cache
from deepksoc.streams import Stream

# Random123's known answers for Philox4x32-10: counter, key, output (its tests/kat_vectors)
KNOWN_ANSWERS = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0),
     (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
]
EDGE_SEEDS = [0, 1, 2**32 - 1, 2**32, 2**63, 2**64 - 1, 12345]
# Two code paths (the kernel and numpy, or the kernel's two loops) run the same IEEE operations
# in the same order, so they agree exactly here; the tests allow two ulps of the largest normal
# (|z| < 9: 2·2⁻⁴⁹ < 4e-15) so that a compiler or CPU that rounded one operation otherwise
# shows as that, while a wrong counter, key or layout (differences of order 1) still fails.
TWO_ULPS = 4e-15


def _same(a, b) -> None:
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=TWO_ULPS)


@pytest.mark.parametrize("counter, key, want", KNOWN_ANSWERS)
def test_philox_gives_random123s_known_answers(counter, key, want):
    assert tuple(int(w) for w in philox.philox(*counter, *key)) == want


def test_the_series_are_the_logarithm_sine_and_cosine_to_rounding():
    """The oracle is libm (numpy): ln over (0, 1], and each normal pair against
    √(−2 ln u₁)·(cos, sin)(2π u₂) of the same words."""
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.random(20000), 2.0 ** -rng.uniform(0, 53, 20000), [1.0, 2.0**-53]])
    np.testing.assert_allclose(philox._log01(x), np.log(x), rtol=4e-16, atol=2e-16)
    o0, o1, o2, o3 = (rng.integers(0, 2**32, 20000, dtype=np.uint64) for _ in range(4))
    z0, z1 = philox._box_muller(o0, o1, o2, o3)
    i1 = ((o0 << np.uint64(21)) ^ (o1 >> np.uint64(11))).astype(np.float64)
    i2 = ((o2 << np.uint64(21)) ^ (o3 >> np.uint64(11))).astype(np.float64)
    r = np.sqrt(-2 * np.log((i1 + 1) * 2.0**-53))
    angle = 2 * math.pi * i2 * 2.0**-53
    np.testing.assert_allclose(z0, r * np.cos(angle), rtol=0, atol=1e-14)
    np.testing.assert_allclose(z1, r * np.sin(angle), rtol=0, atol=1e-14)


def test_the_c_kernel_draws_what_the_reference_computes_bit_for_bit():
    """Not two roundings of one formula: the same integer and IEEE operations (+, −, ×, ÷, √,
    no contraction) in the same order, which every conforming CPU rounds alike (TWO_ULPS)."""
    assert philox.kernel() is not None  # the test machine has a compiler: the kernel runs
    seeds = EDGE_SEEDS + list(range(1000, 1300))
    keys = np.array(seeds, dtype=np.uint64)
    for dims, stream in (((3, 1), Stream.PLANT), ((2,), 9), ((1, 1, 1), 0)):
        z = philox.normals(seeds, stream, 11, dims).numpy()
        pairs = (sum(dims) + 1) // 2
        want = np.moveaxis(philox.reference(keys[None, :], np.arange(11)[:, None], pairs, stream),
                           -1, 1)[:, :sum(dims)]
        _same(z, want)


def test_the_particle_filters_rows_are_the_vectors_numbers_laid_out_particles_last(monkeypatch):
    """philox.rows (vectorised over a row's pairs) against philox.normals (over the seeds):
    the same counters, so the same numbers (TWO_ULPS), from the kernel and from Python."""
    seeds, steps, n_rows, half = EDGE_SEEDS + list(range(40)), 4, 3, 5
    for kernel in (philox.kernel, lambda: None):
        monkeypatch.setattr(philox, "kernel", kernel)
        flat = philox.normals(seeds, Stream.PF_PROCESS, steps, (2 * n_rows * half,), start=7)
        laid = philox.rows(seeds, Stream.PF_PROCESS, steps, n_rows, half, start=7)
        assert laid.shape == (steps, n_rows, len(seeds), 2 * half)
        _same(laid, flat.reshape(steps, n_rows, 2 * half, len(seeds)).transpose(2, 3))


def test_without_a_compiler_the_same_numbers_come_from_python(monkeypatch):
    seeds = EDGE_SEEDS + list(range(50))
    fast = philox.normals(seeds, Stream.PLANT, 30, (2, 1), truncation=1.3)
    monkeypatch.setattr(philox, "kernel", lambda: None)
    slow = philox.normals(seeds, Stream.PLANT, 30, (2, 1), truncation=1.3)
    _same(fast, slow)


def test_the_kernel_fills_its_columns_alike_on_one_thread_and_two():
    seeds = range(3000, 3000 + 40000)  # past the size where the columns are split
    one = philox.normals(seeds, Stream.PLANT, 3, (3, 1), workers=1)
    two = philox.normals(seeds, Stream.PLANT, 3, (3, 1), workers=2)
    assert one.numel() >= philox.PARALLEL_MIN and torch.equal(one, two)


def test_a_kernel_is_built_once_into_its_cache_and_a_failed_build_warns_and_returns_none(
        tmp_path, monkeypatch):
    monkeypatch.setenv(_native.CACHE_ENV, str(tmp_path))
    build = _native.load.__wrapped__  # the uncached loader
    lib = build("philox")
    assert lib is not None and [p.name for p in tmp_path.iterdir()] == [Path(lib._name).name]
    again = build("philox")  # from the cache: nothing built, nothing left beside it
    assert again._name == lib._name and len(list(tmp_path.iterdir())) == 1
    monkeypatch.setenv(_native.CACHE_ENV, str(tmp_path / "other"))
    monkeypatch.setenv("CC", "false")  # a compiler that fails
    monkeypatch.setattr(_native.shutil, "which", lambda name: "/bin/false")
    with pytest.warns(UserWarning, match="cannot be built here.*same numbers in Python"):
        assert build("philox") is None
    assert not any((tmp_path / "other").glob("*.so"))
    monkeypatch.undo()
    (tmp_path / "a-file").write_text("")  # a cache that is a file: the folder is named
    monkeypatch.setenv(_native.CACHE_ENV, str(tmp_path / "a-file"))
    with pytest.warns(UserWarning, match=r"building into .*a-file failed.*DEEPKSOC_NATIVE_CACHE"):
        assert build("philox") is None


def _philox(seed, stream, attempt=0):
    """The stream as the module documents it, made directly: Philox keyed by the seed in the
    low 64 bits, the stream and the attempt above."""
    return np.random.Generator(np.random.Philox(key=seed | (int(stream) << 64) | (attempt << 96)))


def test_draws_2_plant_stream_is_numpys_philox_keyed_by_seed_and_stream_in_step_order():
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


def test_truncation_redraws_a_rejected_vector_from_the_next_attempt_of_its_counter():
    """Every block within the bound; a step whose vector has a block beyond it takes its
    counter's attempt 1 (then 2, …): reconstructed here from the reference itself."""
    t, steps, seed = 1.5, 200, 9
    z = streams.plant_normals([seed], steps, (2, 1), truncation=t)[..., 0].numpy()
    assert (np.linalg.norm(z[:, :2], axis=1) <= t).all() and (np.abs(z[:, 2]) <= t).all()
    want = philox.reference(np.uint64(seed), np.arange(steps), 2, Stream.PLANT)[:, :3]
    attempt = 0
    while True:
        far = (np.linalg.norm(want[:, :2], axis=1) > t) | (np.abs(want[:, 2]) > t)
        reject = np.flatnonzero(far)
        if reject.size == 0:
            break
        attempt += 1
        want[reject] = philox.reference(np.uint64(seed), reject, 2, Stream.PLANT, attempt)[:, :3]
    assert attempt >= 2  # the bound rejects much of the first draws: more than one round
    _same(z, want)


def test_the_draws_2_of_an_older_file_are_drawn_again_and_another_version_is_refused():
    """Draws 2 were numpy's Philox per (seed, stream), seed by seed (:func:`streams.normals`)."""
    for truncation in (None, 1.5):
        old = streams.plant_normals([5, 2**64 - 1], 40, (2, 1), truncation=truncation, draws=2)
        want = streams.normals([5, 2**64 - 1], Stream.PLANT, 40, (2, 1), truncation=truncation)
        assert torch.equal(old, torch.from_numpy(want).permute(1, 2, 0))
    assert streams.DRAWS == 3
    with pytest.raises(ConfigError, match=r"noise draws 1: .*versions \[2, 3\]"):
        simulate.seed_noise(systems.build("paper"), [0], 3, truncation=None, x0="prior", draws=1)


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
    plant = streams.plant_normals(range(seeds), steps, (1, 1), truncation=None).numpy()
    w, v = plant[:, 0].T, plant[:, 1].T  # (seeds, steps): a step's two numbers, one pair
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


def test_a_particle_filters_block_of_draws_left_behind_is_drawn_again_the_same(paper):
    """Counter-based: going back to a step of a block already left reads its numbers again."""
    n = paper.state_dim
    belief = pf.ParticleFilter(paper, particles=6, seeds=[3, 4], horizon=8,
                               mean0=paper.initial_mean.expand(2, n),
                               cov0=paper.initial_cov.expand(2, n, n))
    belief._draws.block = 2
    first = [tuple(t.clone() for t in belief._draws.at(k)) for k in (0, 1)]
    belief._draws.at(5)  # another block
    again = [belief._draws.at(k) for k in (0, 1)]
    for (w, o), (w2, o2) in zip(first, again):
        assert torch.equal(w, w2) and torch.equal(o, o2)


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


@pytest.mark.slow
def test_a_process_killed_while_building_the_kernel_leaves_no_library_and_the_next_builds_it(
        tmp_path):
    """The library is built in a temporary folder and renamed into place: killed between the
    two, the cache holds no library under its name, and the next process builds and uses it
    (and removes the killed build's folder, once it is older than any build takes)."""
    env = {**os.environ, _native.CACHE_ENV: str(tmp_path), "DEEPKSOC_KILL_AT": "native:philox"}
    draw = "from deepksoc import philox; print(float(philox.normals([7], 1, 2, (2,)).sum()))"
    killed = subprocess.run([sys.executable, "-c", draw], env=env, capture_output=True,
                            text=True, timeout=120)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    assert not list(tmp_path.glob("philox-*.so"))
    [left] = tmp_path.glob(".build-*")  # the killed build's folder, told apart by its age:
    young = tmp_path / ".build-inprogress"  # another process's build in progress is young
    young.mkdir()
    old = time.time() - 2 * _native.STALE_BUILD_S
    os.utime(left, (old, old))
    env.pop("DEEPKSOC_KILL_AT")
    done = subprocess.run([sys.executable, "-c", draw], env=env, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(list(tmp_path.glob("philox-*.so"))) == 1
    assert not left.exists() and young.exists()
    want = float(philox.reference(np.uint64(7), np.arange(2), 1, 1).sum())
    assert abs(float(done.stdout) - want) <= 4 * TWO_ULPS
