import numpy as np
import pytest
import torch
from conftest import assert_same_to_rounding, random_linear, rounding_tolerance
from kalman_reference import kalman_predictor

from deepksoc import filters, simulate
from deepksoc.errors import ConfigError, CovarianceError, FilterDivergenceError, ShapeError
from deepksoc.systems import LinearSystem


def _ce_inputs(system, n, T, seed=0):
    g = torch.Generator().manual_seed(seed)
    return simulate.sample_ce_inputs(
        system, n, T, input_signal=simulate.GaussianInput(std=0.5, mean=0.0),
        initial_mean=simulate.GaussianMean(std=2.0, mean=0.0),
        initial_cov=simulate.DiagUniformCov(low=0.1, high=1.0),
        generator=g)


# compile=True pays for torch.compile once per process: slow
COMPILE = [False, pytest.param(True, marks=pytest.mark.slow)]


@pytest.mark.parametrize("filt", ["ekf", "ukf"])
@pytest.mark.parametrize("compile", COMPILE)
def test_batched_rollout_equals_single_trajectory_steps(paper, compile, filt):
    """The fused (compile=True: the unrolled kernel) and eager rollouts of either filter are its
    checked step, one trajectory at a time."""
    mean0, cov0, u = _ce_inputs(paper, 6, 15)
    batched = simulate.rollout(paper, mean0, cov0, u, filter=filters.build(filt), compile=compile)
    assert batched.eta.shape == (6, 16, 9)
    step = filters.build(filt).step
    for b in range(6):
        mean, cov = mean0[b : b + 1], cov0[b : b + 1]
        for k in range(15):
            mean, cov = step(paper, mean, cov, u[b : b + 1, k])
            torch.testing.assert_close(batched.mean[b, k + 1], mean[0], rtol=1e-11, atol=1e-12)
            torch.testing.assert_close(batched.cov[b, k + 1], cov[0], rtol=1e-10, atol=1e-12)


def test_rollout_is_deterministic_bit_for_bit(paper):
    a = simulate.rollout(paper, *_ce_inputs(paper, 20, 30, seed=5))
    b = simulate.rollout(paper, *_ce_inputs(paper, 20, 30, seed=5))
    c = simulate.rollout(paper, *_ce_inputs(paper, 20, 30, seed=6))
    assert torch.equal(a.eta, b.eta)
    assert not torch.equal(a.eta, c.eta)


def test_rollout_starts_at_the_encoded_prior(paper):
    mean0, cov0, u = _ce_inputs(paper, 3, 4)
    r = simulate.rollout(paper, mean0, cov0, u)
    torch.testing.assert_close(r.mean[:, 0], mean0)
    torch.testing.assert_close(r.cov[:, 0], cov0)


def test_rollout_refuses_bad_input(paper):
    mean0, cov0, u = _ce_inputs(paper, 3, 4)
    with pytest.raises(ShapeError, match="u"):
        simulate.rollout(paper, mean0, cov0, u[:2])
    bad = cov0.clone()
    bad[2] = -bad[2]
    with pytest.raises(CovarianceError, match=r"cov0\[2\]"):
        simulate.rollout(paper, mean0, bad, u)
    with pytest.raises(ConfigError, match="compile"):
        simulate.rollout(paper, mean0, cov0, u, compile="yes")


def test_rollout_divergence_names_trajectory_and_step():
    # Unobserved (C = 0) and exploding: Σ_{k+1} = 1e200 Σ_k + 1 overflows to inf.
    sys = LinearSystem(A=[[1e100]], B=[[1.0]], C=[[0.0]], process_cov=[[1.0]],
                       measurement_cov=[[1.0]])
    mean0 = torch.zeros(3, 1, dtype=torch.float64)
    cov0 = torch.tensor([[[1e-250]], [[1.0]], [[1e-250]]], dtype=torch.float64)
    u = torch.zeros(3, 10, 1, dtype=torch.float64)
    with pytest.raises(FilterDivergenceError, match="trajectory 0 at step 3") as info:
        simulate.rollout(sys, mean0, cov0, u)
    assert info.value.trajectories == [0, 1, 2] and info.value.steps == [3, 2, 3]


@pytest.mark.parametrize("filt", ["ekf", "ukf"])
@pytest.mark.parametrize("compile", COMPILE)
@pytest.mark.parametrize("n,p", [(3, 2), (8, 3)], ids=["unrolled backend", "dense backend"])
def test_closed_loop_filter_is_the_kalman_filter_on_a_linear_plant(n, p, compile, filt):
    """n = 3 runs the unrolled scalar kernel, n = 8 (> UNROLL_MAX_DIM) the dense LAPACK one:
    both filters, on both, are the exact Kalman filter on a linear plant."""
    if compile and n > 3:
        pytest.skip("compile=True needs the unrolled backend")
    from deepksoc import _linalg

    assert (_linalg.ops_for(n, p) is _linalg.DENSE) == (n > _linalg.UNROLL_MAX_DIM)
    sys = random_linear(3, n=n, m=1, p=p)
    g = torch.Generator().manual_seed(1)
    noise = simulate.sample_noise(sys, 4, 30, g)
    K = 0.1 * torch.randn(1, n, generator=g, dtype=torch.float64)
    run = simulate.closed_loop(sys, lambda m, c: -(m @ K.T), noise, filter=filters.build(filt),
                               compile=compile)
    assert run.diverged.tolist() == [-1] * 4 and run.filter == filters.build(filt)
    n = lambda t: t.numpy()  # noqa: E731
    for b in range(4):
        ys = [n(sys.C @ run.x[b, k] + noise.v[k, :, b]) for k in range(30)]
        xs, Ps = kalman_predictor(n(sys.A), n(sys.B), n(sys.C), n(sys.D), n(sys.process_cov),
                                  n(sys.measurement_cov), n(sys.initial_mean),
                                  n(sys.initial_cov), n(run.u[b]), ys)
        np.testing.assert_allclose(n(run.mean[b]), np.stack(xs), rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(n(run.cov[b]), np.stack(Ps), rtol=1e-9, atol=1e-10)
        # and the plant is x+ = A x + B u + w
        np.testing.assert_allclose(
            n(run.x[b, 1:]),
            n(run.x[b, :-1] @ sys.A.T + run.u[b] @ sys.B.T + noise.w[:, :, b]), atol=1e-12)


@pytest.mark.parametrize("compile", COMPILE)
def test_closed_loop_common_random_numbers(paper, compile):
    g = torch.Generator().manual_seed(2)
    noise = simulate.sample_noise(paper, 5, 20, g)
    policy = lambda m, c: -0.3 * m[:, 1:2]  # noqa: E731
    a = simulate.closed_loop(paper, policy, noise, compile=compile)
    b = simulate.closed_loop(paper, policy, noise, compile=compile)
    assert torch.equal(a.x, b.x) and torch.equal(a.eta, b.eta)


def test_truncated_noise_respects_the_mahalanobis_bound(paper):
    g = torch.Generator().manual_seed(0)
    noise = simulate.sample_noise(paper, 200, 50, g, truncation=2.0)
    W = paper.process_cov
    w = noise.w.permute(0, 2, 1).reshape(-1, 3)
    md = torch.sqrt(torch.einsum("bi,ij,bj->b", w, torch.linalg.inv(W), w))
    assert float(md.max()) <= 2.0 + 1e-12
    plain = simulate.sample_noise(paper, 200, 50, torch.Generator().manual_seed(0))
    wp = plain.w.permute(0, 2, 1).reshape(-1, 3)
    mdp = torch.sqrt(torch.einsum("bi,ij,bj->b", wp, torch.linalg.inv(W), wp))
    assert float(mdp.max()) > 2.0  # the bound is doing something


def test_noise_statistics_match_the_system(paper):
    noise = simulate.sample_noise(paper, 2000, 50, torch.Generator().manual_seed(4))
    w = noise.w.permute(0, 2, 1).reshape(-1, 3)
    torch.testing.assert_close(torch.cov(w.T), paper.process_cov, atol=0.01, rtol=0)
    assert abs(float(noise.v.var()) - 0.2) < 0.01


def test_closed_loop_marks_diverged_runs_and_keeps_the_others():
    # x⁺ = 10 x + u: unstable without feedback, 10^k overflows after ~310 steps
    sys = LinearSystem(A=[[10.0]], B=[[1.0]], C=[[1.0]], process_cov=[[0.01]],
                       measurement_cov=[[0.01]])
    noise = simulate.sample_noise(sys, 3, 400, torch.Generator().manual_seed(0))

    def policy(mean, cov):  # stabilises rows 0 and 2 (x⁺ = 0.5 x + 9.5 e), leaves row 1
        gain = torch.tensor([[9.5], [0.0], [9.5]], dtype=torch.float64)
        return -gain * mean

    run = simulate.closed_loop(sys, policy, noise)
    assert run.diverged[1] > 0 and run.diverged[0] == -1 and run.diverged[2] == -1
    s = int(run.diverged[1])
    assert bool(torch.isnan(run.x[1, s:]).all())
    assert bool(torch.isfinite(run.x[[0, 2]]).all())


def test_a_state_past_the_divergence_bound_counts_as_diverged_from_that_step():
    """x⁺ = 1.5 x + w with no feedback stays finite for 400 steps (1.5⁴⁰⁰ ≈ 10⁷⁰): only a bound
    calls it diverged, at the first step whose state or estimate passes it."""
    sys = LinearSystem(A=[[1.5]], B=[[1.0]], C=[[1.0]], process_cov=[[0.01]],
                       measurement_cov=[[0.01]])
    noise = simulate.sample_noise(sys, 3, 400, torch.Generator().manual_seed(0))
    zero = lambda mean, cov: torch.zeros(3, 1, dtype=torch.float64)  # noqa: E731
    free = simulate.closed_loop(sys, zero, noise)
    assert free.diverged.tolist() == [-1, -1, -1] and bool(torch.isfinite(free.x).all())
    bounded = simulate.closed_loop(sys, zero, noise, divergence_bound=1e6)
    past = ((free.x.abs() > 1e6) | (free.mean.abs() > 1e6)).any(-1)  # (B, T + 1)
    first = past.int().argmax(1)
    assert bounded.diverged.tolist() == first.tolist() and bool((first > 0).all())
    for b, s in enumerate(first.tolist()):
        assert bool(torch.isnan(bounded.x[b, s:]).all())
        torch.testing.assert_close(bounded.x[b, :s], free.x[b, :s], rtol=0, atol=0)


def test_policy_with_wrong_output_shape_is_refused(paper):
    noise = simulate.sample_noise(paper, 2, 3, torch.Generator().manual_seed(0))
    with pytest.raises(ShapeError, match="policy returned"):
        simulate.closed_loop(paper, lambda m, c: m, noise)


@pytest.mark.parametrize("make,needle", [
    (lambda: simulate.GaussianInput(std=-1, mean=0.0), "std"),
    (lambda: simulate.UniformInput(low=1, high=0), "high > low"),
    (lambda: simulate.DiagUniformCov(low=-1, high=1), "low"),
])
def test_generator_settings_are_validated(make, needle):
    with pytest.raises(ConfigError, match=needle):
        make()


def test_sample_ce_inputs_refuses_non_positive_sizes(paper):
    with pytest.raises(ConfigError, match="n_traj"):
        _ce_inputs(paper, 0, 5)
    with pytest.raises(ConfigError, match="horizon"):
        _ce_inputs(paper, 3, -1)


def test_rollout_into_a_reused_buffer(paper):
    mean0, cov0, u = _ce_inputs(paper, 5, 8)
    fresh = simulate.rollout(paper, mean0, cov0, u)
    buf = torch.full((9, 9, 5), float("nan"), dtype=torch.float64)
    reused = simulate.rollout(paper, mean0, cov0, u, out=buf)
    assert torch.equal(fresh.eta, reused.eta)
    assert reused.eta.data_ptr() == buf.data_ptr()
    with pytest.raises(ShapeError, match="out"):
        simulate.rollout(paper, mean0, cov0, u, out=torch.empty(9, 9, 4, dtype=torch.float64))


def test_huge_but_finite_states_are_not_mistaken_for_divergence():
    sys = LinearSystem(A=[[1.0]], B=[[1.0]], C=[[1.0]], process_cov=[[1.0]], measurement_cov=[[1.0]])
    mean0 = torch.full((4, 1), 1e307, dtype=torch.float64)  # the sum over the batch overflows
    cov0 = torch.ones(4, 1, 1, dtype=torch.float64)
    r = simulate.rollout(sys, mean0, cov0, torch.zeros(4, 3, 1, dtype=torch.float64))
    assert bool(torch.isfinite(r.eta).all())


@pytest.mark.slow
def test_more_compiled_kernels_than_dynamos_recompile_limit():
    """Every CE kernel is one code object bound to a (system, filter); dynamo allows a code
    object a limited number of compilations (8 by default: the ninth (state size, output size,
    filter) fails with FailOnRecompileLimitHit, measured), and deepksoc raises the limit. The
    limit is set to 2 here, so that three kernels show it."""
    from deepksoc.simulate import kernels

    with torch._dynamo.config.patch(recompile_limit=2):
        for n in (1, 2, 3):
            sys = LinearSystem(A=0.5 * torch.eye(n), B=torch.ones(n, 1), C=torch.ones(1, n),
                               process_cov=0.1 * torch.eye(n), measurement_cov=0.2 * torch.eye(1))
            eye = torch.eye(n, dtype=torch.float64).expand(4, n, n)
            out = simulate.rollout(sys, torch.zeros(4, n, dtype=torch.float64), eye,
                                   torch.zeros(4, 2, 1, dtype=torch.float64), compile=True,
                                   filter=filters.build("ekf"))
            assert torch.isfinite(out.eta).all()
        assert torch._dynamo.config.recompile_limit >= kernels.RECOMPILE_LIMIT


def test_huge_page_buffer_holds_a_rollout_and_is_released(paper):
    """Above HUGE_PAGE_MIN_BYTES the output lives in its own mapping: the rollout in it equals
    the one in ordinary memory (two half batches: to rounding, as threads and vector blocks may
    split them otherwise), and dropping the result unmaps it (no growth over many)."""
    import gc
    import os

    from deepksoc.simulate import kernels

    def resident_bytes():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

    T = 2
    B = kernels.HUGE_PAGE_MIN_BYTES // (8 * 9 * (T + 1)) + 1
    mean0, cov0, u = _ce_inputs(paper, B, T)
    big = simulate.rollout(paper, mean0, cov0, u, compile=False)
    half = slice(0, B // 2), slice(B // 2, B)
    small = torch.cat([simulate.rollout(paper, mean0[s], cov0[s], u[s], compile=False).eta
                       for s in half])
    assert_same_to_rounding(big.eta, small, rounding_tolerance(steps=T, width=paper.state_dim), "eta")
    del big
    gc.collect()
    before = resident_bytes()
    kept = [kernels.fresh_buffer((T + 1, 9, B), torch.float64).fill_(1.0) for _ in range(3)]
    assert resident_bytes() - before > 2 * kernels.HUGE_PAGE_MIN_BYTES  # the probe sees memory
    del kept
    for _ in range(20):
        kernels.fresh_buffer((T + 1, 9, B), torch.float64).fill_(1.0)
    assert resident_bytes() - before < 2 * kernels.HUGE_PAGE_MIN_BYTES


@pytest.mark.slow
@pytest.mark.parametrize("filt", ["ekf", "ukf"])
def test_row_wise_compiled_step_equals_the_stacked_one(paper, filt, monkeypatch):
    """The compiled CE step that stores row by row into the buffer (large batches) writes the
    same η as the stacked one and as the eager step."""
    from deepksoc.simulate import kernels

    mean0, cov0, u = _ce_inputs(paper, 7, 12)
    stacked = simulate.rollout(paper, mean0, cov0, u, filter=filters.build(filt), compile=True).eta
    monkeypatch.setattr(kernels, "ROWS_MIN_BATCH", 1)
    rows = simulate.rollout(paper, mean0, cov0, u, filter=filters.build(filt), compile=True).eta
    eager = simulate.rollout(paper, mean0, cov0, u, filter=filters.build(filt), compile=False).eta
    # η₀ too comes from a compiled pass on the row-wise path (step zero): equal up to rounding
    torch.testing.assert_close(rows, stacked, rtol=1e-13, atol=1e-14)
    torch.testing.assert_close(rows, eager, rtol=1e-11, atol=1e-12)


def _bad_rollout_inputs(paper):
    mean0, cov0, u = _ce_inputs(paper, 6, 5)
    nan_mean, inf_u, asym, not_pd = mean0.clone(), u.clone(), cov0.clone(), cov0.clone()
    nan_mean[4, 1] = float("nan")
    inf_u[3, 2, 0] = float("inf")
    asym[2, 0, 1] += 0.5
    not_pd[5] = -not_pd[5]
    # rank two: the last pivot fl(0.1²) − 0.1·0.1 is 0 when rounded as the entry was, and
    # 8e-19 > 0 where fused into one multiply-add (the screen is compiled without)
    singular = cov0.clone()
    singular[1] = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.1], [0.0, 0.1, 0.1 * 0.1]])
    return {"nan mean0": (nan_mean, cov0, u), "inf u": (mean0, cov0, inf_u),
            "asymmetric cov0": (mean0, asym, u), "cov0 not PD": (mean0, not_pd, u),
            "cov0 singular": (mean0, singular, u)}


@pytest.mark.slow
def test_large_batch_path_screens_and_refuses_as_the_eager_checks(paper, monkeypatch):
    """From ROWS_MIN_BATCH trajectories on, a compiled rollout checks its inputs by one fused
    screen (step zero) and its steps by the sums its kernels return; every input the eager
    checks refuse it refuses with the same error and message, divergence is named by
    trajectory and step, huge finite values pass, and valid inputs give the same η."""
    from deepksoc.simulate import kernels

    def outcome(*args, **kw):
        try:
            return simulate.rollout(*args, **kw).eta
        except Exception as exc:  # noqa: BLE001 - compared across the two paths
            return type(exc), str(exc)

    cases = _bad_rollout_inputs(paper)
    eager = {name: outcome(paper, *args, compile=True) for name, args in cases.items()}
    mean0, cov0, u = _ce_inputs(paper, 6, 5)
    small = simulate.rollout(paper, mean0, cov0, u, compile=True).eta
    monkeypatch.setattr(kernels, "ROWS_MIN_BATCH", 1)
    for name, args in cases.items():
        got = outcome(paper, *args, compile=True)
        assert isinstance(eager[name], tuple) and got == eager[name], name
    torch.testing.assert_close(simulate.rollout(paper, mean0, cov0, u, compile=True).eta, small,
                               rtol=1e-13, atol=1e-14)
    exploding = LinearSystem(A=[[1e100]], B=[[1.0]], C=[[0.0]], process_cov=[[1.0]],
                             measurement_cov=[[1.0]])
    cov = torch.tensor([[[1e-250]], [[1.0]], [[1e-250]]], dtype=torch.float64)
    with pytest.raises(FilterDivergenceError, match="trajectory 0 at step 3") as info:
        simulate.rollout(exploding, torch.zeros(3, 1, dtype=torch.float64), cov,
                         torch.zeros(3, 10, 1, dtype=torch.float64), compile=True)
    assert info.value.trajectories == [0, 1, 2] and info.value.steps == [3, 2, 3]
    plain = LinearSystem(A=[[1.0]], B=[[1.0]], C=[[1.0]], process_cov=[[1.0]],
                         measurement_cov=[[1.0]])
    huge = simulate.rollout(plain, torch.full((4, 1), 1e307, dtype=torch.float64),
                            torch.ones(4, 1, 1, dtype=torch.float64),
                            torch.zeros(4, 3, 1, dtype=torch.float64), compile=True)
    assert bool(torch.isfinite(huge.eta).all())


