"""deepksoc.filters and deepksoc.pf: the filter values and their records, the particle filter
against the exact Kalman filter, systematic resampling, and the filter checks of the pipeline."""

import dataclasses

import numpy as np
import pytest
import torch
from conftest import eval_settings, paper_cost, random_linear
from kalman_reference import kalman_predictor

from deepksoc import design, evaluation, filters, pf, policies, simulate, systems
from deepksoc.errors import ConfigError, FilterMismatchError

COST = paper_cost()
EVAL = eval_settings()
EKF, UKF = filters.build("ekf"), filters.build("ukf")


def test_filters_are_built_from_their_config_and_round_trip_through_their_record():
    ukf = filters.build("ukf")
    assert isinstance(ukf, filters.UKF) and (ukf.alpha, ukf.beta, ukf.kappa) == (1.0, 2.0, 0.0)
    assert isinstance(filters.build("ekf"), filters.EKF)
    other = filters.UKF(alpha=0.5, beta=2.0, kappa=1.0)
    for f in (filters.build("ekf"), ukf, other):
        assert filters.from_record(f.params()) == f
    assert filters.from_record(None) == filters.EKF()  # files from before the records: eKF data
    assert ukf != other and hash(ukf) != hash(other)  # kernels are cached per filter value
    with pytest.raises(ConfigError, match="unknown filter 'kf'"):
        filters.build("kf")
    # the particle filter: built from its config; asked for a CE step, refused by name
    pf_ = filters.build("pf")
    assert pf_ == filters.PF(particles=2000) and not pf_.gaussian
    with pytest.raises(ConfigError, match="filter=pf: the particle filter has no certainty-"):
        pf_.certainty_equivalent()
    assert ukf.certainty_equivalent() is ukf and ukf.gaussian
    assert (EKF.file_suffix, ukf.file_suffix, EKF.describe()) == ("", "_ukf", "eKF")
    for bad in (1, 0, 2.5, True, "100"):
        with pytest.raises(ConfigError, match="filter.particles must be an integer >= 2"):
            filters.PF(particles=bad)
    with pytest.raises(ConfigError, match="unknown recorded filter"):
        filters.from_record({"name": "enkf"})


def test_a_mismatch_names_both_filters_and_the_way_out():
    ekf_, ukf_ = filters.build("ekf"), filters.build("ukf")
    filters.check_recorded(ukf_, ukf_, "x")
    filters.check_recorded(None, ukf_, "x")  # nothing recorded: nothing to check
    with pytest.raises(FilterMismatchError, match=r"model m.pt was made with the UKF\(alpha=1, "
                       r"beta=2, kappa=0\), the configured filter is the eKF.*filter=ukf.*k=true"):
        filters.check_recorded(ukf_, ekf_, "model m.pt", key="k")
    with pytest.warns(UserWarning, match="going on with the eKF"):
        filters.check_recorded(ukf_, ekf_, "model m.pt", allow=True, key="k")


def test_systematic_resampling_keeps_each_particle_floor_or_ceil_of_m_times_its_weight():
    g = torch.Generator().manual_seed(0)
    B, M = 50, 37
    w = torch.rand(B, M, generator=g, dtype=torch.float64) ** 3
    w = w / w.sum(-1, keepdim=True)
    idx = pf.systematic_resample(w, torch.rand(B, generator=g, dtype=torch.float64))
    ones = torch.ones(B, M, dtype=torch.float64)
    counts = torch.zeros(B, M, dtype=torch.float64).scatter_add_(1, idx, ones)
    assert torch.all(counts >= torch.floor(M * w) - 1e-9) and torch.all(counts <= torch.ceil(M * w) + 1e-9)
    assert torch.all(idx[:, 1:] >= idx[:, :-1])  # a sorted grid gives sorted indices


def _pf_error(sys, noise, K, M):
    """Standardised RMS distance of the particle filter's predictive moments from the Kalman
    predictor's, over seeds and steps, on a closed loop of the linear plant."""
    run = simulate.closed_loop(sys, lambda m, c: -(m @ K.T), noise, compile=False)
    B, N = run.u.shape[:2]
    pm, pc = pf.bootstrap(sys, run.u, run.y, particles=M, seeds=range(B))
    a = [t.numpy() for t in (sys.A, sys.B, sys.C, sys.D, sys.process_cov, sys.measurement_cov)]
    mean_err, cov_err = [], []
    for b in range(B):
        xs, Ps = kalman_predictor(*a, sys.initial_mean.numpy(), sys.initial_cov.numpy(),
                                  run.u[b].numpy(), run.y[b].numpy())
        xs, Ps = np.stack(xs[:N]), np.stack(Ps[:N])
        std = np.sqrt(np.diagonal(Ps, axis1=1, axis2=2))
        mean_err.append((pm[b].numpy() - xs) / std)
        cov_err.append((pc[b].numpy() - Ps) / (std[:, :, None] * std[:, None, :]))
    return float(np.sqrt(np.mean(np.square(mean_err)))), float(np.sqrt(np.mean(np.square(cov_err))))


def test_the_particle_filter_converges_to_the_kalman_filter_as_particles_grow():
    """On a linear-Gaussian plant the Bayes posterior is the Kalman filter's: the particle
    filter's mean and covariance approach it with an error that shrinks like 1/√M."""
    # the configured linear plant: its measurements are no sharper than the prediction, so the
    # bootstrap proposal keeps most particles alive (a sharp likelihood would need far more)
    sys = systems.build("linear")
    g = torch.Generator().manual_seed(3)
    noise = simulate.sample_noise(sys, 6, 25, g)
    K = 0.1 * torch.randn(1, 2, generator=g, dtype=torch.float64)
    errors = {M: _pf_error(sys, noise, K, M) for M in (200, 3200)}
    for M, (mean_err, cov_err) in errors.items():
        # a standardised error of c/√M: c ≈ 1 for independent draws, more for resampled ones
        assert mean_err < 3 / np.sqrt(M) and cov_err < 5 / np.sqrt(M), (M, mean_err, cov_err)
    assert errors[3200][0] < errors[200][0] / 2  # ×16 particles: ~×4 smaller


@pytest.mark.slow  # a compilation
def test_the_compiled_particle_filter_step_draws_and_computes_what_the_eager_one_does():
    """The fused step compiled by torch.compile against the same step eager, on light-dark
    (Σv depends on the state: the per-particle Cholesky and log-determinant), innovation
    included: the same draws, the same numbers to rounding (sums in another order); and the
    eager step is the three stepwise calls, bit for bit."""
    system = systems.build("light_dark")
    B, M, T, n = 5, 96, 6, system.state_dim
    g = torch.Generator().manual_seed(1)
    u = torch.randn(B, T, system.input_dim, generator=g, dtype=torch.float64)
    y = 3 * torch.randn(B, T, system.output_dim, generator=g, dtype=torch.float64)
    y[1, 2] = float("nan")  # a diverged seed's step: left unweighted on both paths
    prior = dict(mean0=system.initial_mean.expand(B, n), cov0=system.initial_cov.expand(B, n, n))
    beliefs = [pf.ParticleFilter(system, particles=M, seeds=range(7, 7 + B), horizon=T,
                                 compile=c, **prior) for c in (True, False, False)]
    compiled, eager, stepwise = beliefs
    for k in range(T):
        compiled, *fast = compiled.step(u[:, k], y[:, k])
        before = eager
        eager, *slow = eager.step(u[:, k], y[:, k])
        assert before.k == k and eager.k == k + 1  # a belief is a value: stepping leaves it as it was
        innovation = stepwise.innovation(u[:, k])
        updated, filtered = stepwise.update(u[:, k], y[:, k])
        stepwise = updated.predict(u[:, k])
        assert torch.equal(slow[0], filtered) and all(map(torch.equal, slow[1], innovation))
        assert torch.equal(eager.X, stepwise.X)
        torch.testing.assert_close(fast[0], slow[0], rtol=1e-12, atol=1e-12)
        for a, b in zip(fast[1], slow[1]):
            torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(compiled.X, eager.X, rtol=1e-12, atol=1e-12)
        for a, b in zip(compiled.moments(), eager.moments()):
            torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    assert compiled._compiled  # it did not fall back to the eager step


def test_the_particle_filter_is_seeded_per_seed_and_refuses_bad_settings(paper):
    g = torch.Generator().manual_seed(0)
    u = torch.randn(3, 10, 1, generator=g, dtype=torch.float64)
    y = torch.randn(3, 10, 1, generator=g, dtype=torch.float64)
    a = pf.bootstrap(paper, u, y, particles=50, seeds=[5, 6, 7])
    b = pf.bootstrap(paper, u[1:], y[1:], particles=50, seeds=[6, 7])
    torch.testing.assert_close(a[0][1:], b[0], rtol=0, atol=1e-12)
    with pytest.raises(ConfigError, match="eval.particles"):
        pf.bootstrap(paper, u, y, particles=1, seeds=[1, 2, 3])
    with pytest.raises(ConfigError, match="2 seeds for 3"):
        pf.bootstrap(paper, u, y, particles=10, seeds=[1, 2])


def test_evaluate_runs_every_policy_with_its_filter_and_refuses_a_model_of_another(paper):
    K = design.ce_gain(paper, COST).K
    soc = policies.CELQR(K, COST)
    soc.record = policies.PolicyRecord(filter=UKF)  # as an SOC-LQR policy of a UKF model records it
    run = dict(n_seeds=2, horizon=30, seed=0, x0="zero")
    with pytest.raises(FilterMismatchError, match="policy 'soc'.*UKF.*eKF.*eval.allow_filter_mismatch"):
        evaluation.evaluate(paper, {"soc": soc}, **run, **EVAL)
    ev = evaluation.evaluate(paper, {"soc": soc, "ce": policies.CELQR(K, COST)}, **run,
                           **{**EVAL, "filter": UKF, "posterior": "pf"})
    assert {r["filter"] for r in ev.rows} == {"ukf"} and (ev.filter, ev.filter_label) == ("ukf", "UKF")
    assert all(np.isfinite(r["posterior_error"]) and r["posterior_trace"] > 0 for r in ev.rows)
    with pytest.warns(UserWarning, match="going on with the eKF"):
        evaluation.evaluate(paper, {"soc": soc}, **run, **{**EVAL, "allow_filter_mismatch": True})


def test_the_ukf_and_ekf_closed_loops_differ_only_in_the_filter(paper):
    """Same seeds, same policy: the true state's noise is common, the filters' estimates are not."""
    K = design.ce_gain(paper, COST).K
    noise = simulate.seed_noise(paper, range(3), 40, truncation=None, x0="zero")
    policy = policies.CELQR(K, COST)
    a = simulate.closed_loop(paper, policy, noise, filter=EKF, compile=False)
    b = simulate.closed_loop(paper, policy, noise, filter=UKF, compile=False)
    torch.testing.assert_close(a.x[:, :1], b.x[:, :1])  # x0 and the first input are the prior's
    assert not torch.allclose(a.eta[:, 5:], b.eta[:, 5:])


def test_a_closed_loop_with_the_particle_filter_feeds_the_policy_its_particles_moments(paper):
    """filter=pf in the loop: η_k is the mean and covariance of the particles that have seen
    y_0 … y_{k−1}, x_{k|k} their weighted mean, the innovation moments theirs; exactly the
    stepwise particle filter run afterwards on the loop's u and y, from its own stream; and two
    runs are identical."""
    seeds, T, M = [3, 4, 5], 12, 64
    noise = simulate.seed_noise(paper, seeds, T, truncation=None, x0="prior")
    K = design.ce_gain(paper, COST).K
    run = simulate.closed_loop(paper, lambda m, c: -(m @ K.T), noise, filter=filters.PF(particles=M))
    B, n = len(seeds), paper.state_dim
    again = pf.ParticleFilter(paper, particles=M, seeds=seeds, horizon=T,
                              mean0=paper.initial_mean.expand(B, n),
                              cov0=paper.initial_cov.expand(B, n, n), streams=pf.LOOP_STREAMS)
    for k in range(T):
        mean, cov = again.moments()
        torch.testing.assert_close(run.mean[:, k], mean, rtol=0, atol=0)
        torch.testing.assert_close(run.cov[:, k], cov, rtol=1e-12, atol=1e-14)  # via Cholesky
        y_hat, S = again.innovation(run.u[:, k])
        updated, mean_filt = again.update(run.u[:, k], run.y[:, k])
        again = updated.predict(run.u[:, k])
        torch.testing.assert_close(run.mean_filt[:, k], mean_filt, rtol=0, atol=0)
        torch.testing.assert_close(run.innovation[0][:, k], y_hat, rtol=0, atol=0)
        torch.testing.assert_close(run.innovation[1][:, k], S, rtol=0, atol=0)
    torch.testing.assert_close(run.mean[:, T], again.moments()[0], rtol=0, atol=0)
    rerun = simulate.closed_loop(paper, lambda m, c: -(m @ K.T), noise, filter=filters.build("pf"))
    assert run.filter.particles == M and rerun.filter == filters.build("pf")
    twice = simulate.closed_loop(paper, lambda m, c: -(m @ K.T), noise, filter=filters.PF(particles=M))
    assert torch.equal(run.eta, twice.eta) and torch.equal(run.u, twice.u)


def test_evaluate_with_the_particle_filter_reports_its_consistency(paper):
    """CE-LQR fed by the particle filter: rows of filter 'pf', finite NEES and NIS (from the
    particles' innovation moments, by hand here), and a yardstick beside it that is a run of
    its own (another stream)."""
    pol = {"ce_lqr": policies.CELQR(design.ce_gain(paper, COST).K, COST)}
    ev = evaluation.evaluate(paper, pol, n_seeds=3, horizon=15, seed=7, x0="prior",
                           **{**EVAL, "filter": filters.build("pf"), "posterior": "pf",
                              "particles": 40})
    rows = ev.rows
    assert {r["filter"] for r in rows} == {"pf"} and len(rows) == 3
    noise = simulate.seed_noise(paper, [7, 8, 9], 15, truncation=None, x0="prior")
    run = simulate.closed_loop(paper, pol["ce_lqr"], noise, filter=filters.build("pf"))
    y_hat, S = run.innovation
    r = run.y - y_hat
    nis = (r[..., 0] ** 2 / S[..., 0, 0]).mean(1)
    for row, want in zip(rows, nis.tolist(), strict=True):
        assert row["nis"] == pytest.approx(want, rel=1e-9)
        assert np.isfinite(row["nees"]) and row["posterior_error"] != pytest.approx(row["estimation_error"])


class _ProtocolEKF(filters.EKF):
    """The eKF without its fast path: the closed loop steps it through the belief-filter
    protocol (start, innovation, update, predict, moments) as it does the particle filter."""

    gaussian = False


class _ProtocolUKF(filters.UKF):
    gaussian = False


@pytest.mark.parametrize("fast,slow", [(EKF, _ProtocolEKF()),
                                       (UKF, _ProtocolUKF(alpha=1.0, beta=2.0, kappa=0.0))],
                         ids=["ekf", "ukf"])
def test_the_fused_kernel_and_the_protocol_step_the_same_closed_loop(paper, fast, slow):
    """closed_loop has one loop body: a Gaussian filter's fused kernel (the fast path) and the
    protocol every filter implements give the same run, the innovation moments included."""
    noise = simulate.seed_noise(paper, range(4), 30, truncation=None, x0="prior")
    K = design.ce_gain(paper, COST).K
    a = simulate.closed_loop(paper, lambda m, c: -(m @ K.T), noise, filter=fast, compile=False)
    b = simulate.closed_loop(paper, lambda m, c: -(m @ K.T), noise, filter=slow, compile=False)
    for name in ("x", "eta", "mean_filt", "u", "y"):
        torch.testing.assert_close(getattr(b, name), getattr(a, name), rtol=1e-12, atol=1e-12,
                                   msg=name)
    for got, want in zip(b.innovation, a.innovation, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)


def test_library_functions_take_filter_objects_and_refuse_names(paper):
    noise = simulate.seed_noise(paper, [0], 3, truncation=None, x0="zero")
    with pytest.raises(ConfigError, match=r"expected a deepksoc filter object, got 'ukf'.*build\('ukf'\)"):
        simulate.closed_loop(paper, lambda m, c: -m[:, :1], noise, filter="ukf")
    with pytest.raises(ConfigError, match="unknown filter 'kf'; choose one of ekf, pf, ukf"):
        filters.build("kf")
    with pytest.raises(ConfigError, match="must build a deepksoc.filters.BeliefFilter"):
        filters.build({"_target_": "builtins.dict"})


# -- the belief's stochastic transition --------------------------------------------------------

def _beliefs(system, B, seed):
    g = torch.Generator().manual_seed(seed)
    n, m = system.state_dim, system.input_dim
    mean = system.initial_mean + torch.randn(B, n, generator=g, dtype=torch.float64)
    low = 0.3 * torch.randn(B, n, n, generator=g, dtype=torch.float64)
    cov = system.initial_cov + low @ low.mT
    return mean, cov, 2 * torch.randn(B, m, generator=g, dtype=torch.float64)


def _measured(filt, system, mean, cov, u, eps):
    """The filter's measured step with y = ŷ + L_S ε (its own predictive distribution)."""
    belief = filters.Gaussian(mean, cov)
    ahead = filt.predict(system, belief, u) if filt.timing == "current" else belief
    y_hat, S = filt.innovation(system, ahead, u)
    y = y_hat + (torch.linalg.cholesky(S) @ eps[..., None])[..., 0]
    return filt.transition(system, mean, cov, u, y)


LINEAR_GAUSSIAN = [(f, timing) for f in ("ekf", "ukf") for timing in ("predicted", "current")]


@pytest.mark.parametrize("name,timing", LINEAR_GAUSSIAN)
def test_the_next_mean_is_the_ce_mean_plus_the_gain_times_the_innovation(name, timing):
    """Where the step's mean is affine in y (a linear plant, either timing; Åström–Helmersson's
    integrator under current timing) the stochastic transition is exact: the measured step with
    y = ŷ + L_S ε lands at mean + Gε for any ε, and the covariance is the CE step's."""
    for system, timings in ((random_linear(3, n=3, m=1, p=2), (timing,)),
                            (systems.build("astrom_helmersson_b05"), ("current",))):
        if timing not in timings:
            continue
        filt = dataclasses.replace(filters.build(name, system), timing=timing)
        mean, cov, u = _beliefs(system, 5, 0)
        t = filt.belief_transition(system, mean, cov, u)
        ce = filt.transition(system, mean, cov, u)
        torch.testing.assert_close(t.mean, ce.mean)
        torch.testing.assert_close(t.cov, ce.cov)
        for eps in torch.eye(system.output_dim, dtype=torch.float64) * 1.7:
            out = _measured(filt, system, mean, cov, u, eps.expand(5, -1))
            torch.testing.assert_close(out.mean, t.mean + (t.gain @ eps[:, None])[..., 0],
                                       rtol=1e-9, atol=1e-9)
            torch.testing.assert_close(out.cov, t.cov, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_the_affine_update_is_the_kalman_update_and_the_updates_it_summarises(name):
    """One pass of ``affine_update`` gives (x, Σ⁺, ŷ, S, gain): on a linear-Gaussian plant the
    textbook update (ŷ = Cx + Du, S = CΣCᵀ + Σv, K = ΣCᵀS⁻¹, Σ⁺ = Σ − KSKᵀ); on
    Åström–Helmersson's integrator and light-dark (two measurements, Σv depending on x) the
    protocol's own reading of it from p + 1 updates, to rounding."""
    system = random_linear(5, n=3, m=1, p=2)
    filt = filters.build(name, system)
    mean, cov, u = _beliefs(system, 5, 0)
    got = filt.affine_update(system, filters.Gaussian(mean, cov), u)
    C, S = system.C, system.C @ cov @ system.C.T + system.measurement_cov
    K = cov @ C.T @ torch.linalg.inv(S)
    want = (mean, cov - K @ S @ K.mT, mean @ C.T + u @ system.D.T, S, K)
    for a, b in zip(got, want, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    for plant in ("astrom_helmersson_b05", "light_dark"):
        system = systems.build(plant)
        filt = filters.build(name, system)
        g = torch.Generator().manual_seed(2)
        n = system.state_dim
        mean = torch.randn(6, n, generator=g, dtype=torch.float64)
        cov = torch.diag_embed(0.1 + torch.rand(6, n, generator=g, dtype=torch.float64))
        u = torch.randn(6, system.input_dim, generator=g, dtype=torch.float64)
        belief = filters.Gaussian(mean, cov)
        own = filt.affine_update(system, belief, u)
        probed = filters.GaussianFilter._affine_update(filt, system, belief, u)
        for a, b in zip(own, probed, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("timing", ["predicted", "current"])
def test_monte_carlo_over_the_predictive_measurement_reproduces_the_transitions_moments(timing):
    """y drawn from N(ŷ, S), the filter's own predictive distribution: the next means' sample
    mean and covariance are the CE mean and G Gᵀ (to the Monte Carlo error), on
    Åström–Helmersson's integrator, where var b̂⁺ = P − P⁺ exactly."""
    system = systems.build("astrom_helmersson_b05")
    filt = dataclasses.replace(filters.build("ekf", system), timing=timing)
    M = 20000
    mean, cov, u = (t[:1].expand(M, *t.shape[1:]) for t in _beliefs(system, 1, 4))
    g = torch.Generator().manual_seed(1)
    out = _measured(filt, system, mean, cov, u, torch.randn(M, 1, generator=g, dtype=torch.float64))
    t = filt.belief_transition(system, mean[:1], cov[:1], u[:1])
    spread = (t.gain @ t.gain.mT)[0]
    torch.testing.assert_close(out.mean.mean(0), t.mean[0],
                               atol=5 * float(spread.diagonal().max().sqrt()) / M**0.5, rtol=0)
    torch.testing.assert_close(torch.cov(out.mean.T), spread, rtol=0.05, atol=1e-9)
    if timing == "current":
        P, P_next = cov[0, 1, 1], t.cov[0, 1, 1]
        torch.testing.assert_close(spread[1, 1], P - P_next - system.process_cov[1, 1],
                                   rtol=1e-9, atol=1e-12)


def test_the_particle_filter_has_no_belief_transition_and_says_so_where_it_refuses_its_ce_step():
    with pytest.raises(ConfigError, match="filter=pf: the particle filter has no "
                                          "certainty-equivalence dynamics"):
        filters.PF(particles=10).certainty_equivalent().belief_transition(None, None, None, None)
