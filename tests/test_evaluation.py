import csv
import functools
import math

import numpy as np
import pytest
import scipy.linalg
import torch
from conftest import eval_settings, fit_dmd, paper_cost

from deepksoc import design, evaluation, models, policies, simulate, streams
from deepksoc.costs import Cost, Objective
from deepksoc.errors import ConfigError, ModelFileError, ShapeError
from deepksoc.systems import LinearSystem

COST = paper_cost()
EVAL = eval_settings()


def _lqg_system():
    return LinearSystem(A=[[1.1, 0.2], [0.0, 0.9]], B=[[0.0], [1.0]], C=[[1.0, 0.0], [0.0, 1.0]],
                        process_cov=[[0.1, 0.0], [0.0, 0.1]],
                        measurement_cov=[[0.01, 0.0], [0.0, 0.01]], name="lqg")


@pytest.mark.slow  # 100 seeds x 1000 steps: a statistical oracle (its transient uses 0.6 of the slack)
def test_ce_lqr_cost_agrees_with_lqg_theory():
    sys = _lqg_system()
    A, B, W, V = (t.numpy() for t in (sys.A, sys.B, sys.process_cov, sys.measurement_cov))
    res = design.ce_gain(sys, COST)
    K = res.K.numpy()
    P = scipy.linalg.solve_discrete_are(A, B, np.eye(2), np.eye(1))
    S = np.eye(1) + B.T @ P @ B
    Sigma = scipy.linalg.solve_discrete_are(A.T, np.eye(2), W, V)  # steady Σ_{k|k-1}
    # u = −K x̂ with x = x̂ + e: average cost = tr(PW) + E[eᵀKᵀSKe] = tr(PW) + tr(KᵀSKΣ)
    theory = np.trace(P @ W) + np.trace(K.T @ S @ K @ Sigma)
    floor = np.trace(P @ W)
    ev = evaluation.evaluate(sys, {"ce": policies.CELQR(res.K, COST),
                                 "full": policies.FullInformationLQR(res.K, COST)},
                           n_seeds=100, horizon=1000, seed=0, x0="prior", **EVAL)
    for name, target in (("ce", theory), ("full", floor)):
        v = ev.column(name, "realised_cost")
        se = v.std(ddof=1) / np.sqrt(v.size)
        assert abs(v.mean() - target) < 4 * se + 0.01 * target, (name, v.mean(), target)
    # the estimation term is what separates them
    assert theory > floor


def test_common_random_numbers_identical_policies_identical_rows(paper):
    K = design.ce_gain(paper, COST).K
    ev = evaluation.evaluate(paper, {"a": policies.CELQR(K, COST), "b": policies.CELQR(K.clone(), COST)},
                           n_seeds=6, horizon=50, seed=3, x0="prior",
                           **{**EVAL, "posterior": "pf"})  # the particle filter's draws too
    rows_a = [_seeded(r, "policy") for r in ev.rows if r["policy"] == "a"]
    rows_b = [_seeded(r, "policy") for r in ev.rows if r["policy"] == "b"]
    assert rows_a == rows_b


def _seeded(row, *drop):
    """A results row without the policy's wall time (a measurement of this machine, not a
    function of the seed) and without ``drop``."""
    return {k: v for k, v in row.items() if k not in ("online_compute", *drop)}


def test_a_seed_does_not_depend_on_how_many_seeds_run(paper):
    K = design.ce_gain(paper, COST).K
    run = dict(horizon=40, seed=7, x0="prior", **{**EVAL, "posterior": "pf"})
    few = evaluation.evaluate(paper, {"ce": policies.CELQR(K, COST)}, n_seeds=2, **run)
    many = evaluation.evaluate(paper, {"ce": policies.CELQR(K, COST)}, n_seeds=5, **run)
    assert [_seeded(r) for r in few.rows] == [_seeded(r) for r in many.rows[:2]]


def test_metrics_match_their_definitions_with_coupled_weights():
    """Every metric against a hand computation on one run, with non-diagonal Q and R."""
    sys = LinearSystem(A=[[0.9, 0.2], [0.0, 0.7]], B=[[1.0, 0.0], [0.5, 1.0]], C=[[1.0, 0.0]],
                       process_cov=[[0.1, 0.02], [0.02, 0.1]], measurement_cov=[[0.2]],
                       informative_threshold=0.3)
    Q = torch.tensor([[2.0, 0.5], [0.5, 1.0]], dtype=torch.float64)
    R = torch.tensor([[1.0, 0.3], [0.3, 0.8]], dtype=torch.float64)
    cost = Cost(Q=Q.tolist(), R=R.tolist(), uncertainty_weight=1.0, weighting="paper")
    K = design.ce_gain(sys, cost).K
    noise = simulate.seed_noise(sys, [0, 1], 30, truncation=None, x0="prior")
    run = simulate.closed_loop(sys, policies.CELQR(K, cost), noise)
    x, u, mean, cov = run.x[1], run.u[1], run.mean[1], run.cov[1]
    N = 30

    def q(v, M):
        return float(v @ M @ v)

    def tr(M):
        return float(torch.trace(M))

    objectives = {
        "paper": Objective(cost.replace(uncertainty_weight=2.5)),
        "reference": Objective(cost.replace(uncertainty_weight=0.7, weighting="reference")),
        "true state": Objective(cost.replace(uncertainty_weight=0.0), on_true_state=True),
    }
    m = {name: evaluation.run_metrics(sys, run, cost, obj) for name, obj in objectives.items()}
    est = [q(mean[k], Q) + tr(Q @ cov[k]) for k in range(N + 1)]
    realised = (sum(q(x[k], Q) + q(u[k], R) for k in range(N)) + q(x[N], Q)) / N
    wide = (sum(est[k] + q(u[k], R) for k in range(N)) + est[N]) / N
    paper_obj = [q(mean[k], Q) + 2.5 * tr(Q @ cov[k]) for k in range(N + 1)]
    ref_obj = [0.7 * tr(cov[k]) for k in range(N + 1)]
    expected = {
        "realised_cost": realised,
        "wide_sense_cost": wide,
        "reference_cost": sum(tr(Q @ cov[k]) + q(u[k], R) for k in range(N)) / N,
        "estimation_error": sum(float(((mean[k] - x[k]) ** 2).sum()) for k in range(N)) / N,
        "trace_cov": sum(tr(cov[k]) for k in range(N)) / N,
        "frac_observable": sum(float(x[k].sum() >= 0.3) for k in range(N)) / N,
    }
    expected["estimation_error_per_entry"] = expected["estimation_error"] / 2
    for name, value in expected.items():
        assert float(m["paper"][name][1]) == pytest.approx(value, rel=1e-12), name
    assert float(m["paper"]["design_objective"][1]) == pytest.approx(
        (sum(paper_obj[k] + q(u[k], R) for k in range(N)) + paper_obj[N]) / N, rel=1e-12)
    assert float(m["reference"]["design_objective"][1]) == pytest.approx(
        (sum(ref_obj[k] + q(u[k], R) for k in range(N)) + ref_obj[N]) / N, rel=1e-12)
    assert float(m["true state"]["design_objective"][1]) == pytest.approx(realised, rel=1e-12)
    assert float(m["paper"]["design_weight"][1]) == 2.5
    assert np.isnan(float(evaluation.run_metrics(sys, run, cost, None)["design_objective"][1]))


def test_diverged_seeds_are_reported_not_folded_into_medians():
    # x⁺ = 10³⁰ x overflows within a dozen steps
    sys = LinearSystem(A=[[1e30]], B=[[1.0]], C=[[1.0]], process_cov=[[0.01]],
                       measurement_cov=[[0.01]])
    ev = evaluation.evaluate(sys, {"zero": policies.ZeroInput(1)}, n_seeds=3, horizon=30, seed=0,
                           x0="prior", **EVAL)
    assert ev.diverged["zero"] == [0, 1, 2]
    assert np.isnan(ev.column("zero", "realised_cost")).all()
    table = evaluation.summary_table(ev)
    assert "3/3" in table and "–" in table


def test_a_run_that_grows_without_bound_is_counted_diverged_and_the_bound_reported(tmp_path):
    """x⁺ = 1.5 x with no feedback stays finite (NaN never comes): the bound is what counts it."""
    sys = LinearSystem(A=[[1.5]], B=[[1.0]], C=[[1.0]], process_cov=[[0.01]],
                       measurement_cov=[[0.01]])
    run = functools.partial(evaluation.evaluate, sys, {"zero": policies.ZeroInput(1)}, n_seeds=3,
                            horizon=200, seed=0, x0="prior")
    free = run(**EVAL)
    assert free.diverged["zero"] == []
    ev = run(**eval_settings(divergence_bound=1e6))
    assert ev.diverged["zero"] == [0, 1, 2] and ev.divergence_bound == 1e6
    paths = evaluation.write_results(ev, tmp_path)
    assert "passed ±1e+06 (eval.divergence_bound)" in paths["summary"].read_text()
    # the console's table fits 120 columns even with costs of 10⁷⁰ and their intervals
    console = evaluation.console_table(free)
    assert max(map(len, console.splitlines())) <= 120 and "realised_cost" in console
    assert len(evaluation.summary_table(free).splitlines()[0]) > 120  # the full one does not
    saved = evaluation.save_evaluation(ev, tmp_path / "evaluation.json")
    assert evaluation.load_evaluation(saved).divergence_bound == 1e6


def test_results_files(tmp_path, paper):
    K = design.ce_gain(paper, COST).K
    ev = evaluation.evaluate(paper, {"ce_lqr": policies.CELQR(K, COST), "zero": policies.ZeroInput(1)},
                           n_seeds=4, horizon=30, seed=0, x0="prior", **EVAL)
    assert set(evaluation.write_results(ev, tmp_path / "plain")) == {"summary", "results"}
    assert not list((tmp_path / "plain").glob("*.png"))  # figures only when asked
    paths = evaluation.write_results(ev, tmp_path, threshold=3.0, figures=True)
    with open(paths["results"]) as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0].keys()) == evaluation.COLUMNS
    assert len(rows) == 8 and {r["policy"] for r in rows} == {"ce_lqr", "zero"}
    assert paths["fig3"].stat().st_size > 1000 and paths["fig4"].stat().st_size > 1000
    assert "ce_lqr" in paths["summary"].read_text()
    assert not list(tmp_path.glob(".*part"))
    # the draws the seeds used, recorded where the numbers are: read back from the saved file
    assert f"4 seeds (noise draws {streams.DRAWS}: " in paths["summary"].read_text()
    saved = evaluation.load_evaluation(evaluation.save_evaluation(ev, tmp_path / "ev.json"))
    assert streams.draws_of(saved.meta) == streams.DRAWS


def test_bad_evaluation_settings_are_refused(paper):
    with pytest.raises(ConfigError, match="n_seeds"):
        evaluation.evaluate(paper, {"z": policies.ZeroInput(1)}, n_seeds=0, horizon=5, seed=0,
                          x0="prior", **EVAL)
    with pytest.raises(ConfigError, match="x0"):
        evaluation.evaluate(paper, {"z": policies.ZeroInput(1)}, n_seeds=1, horizon=5, seed=0,
                          x0="random", **EVAL)
    with pytest.raises(ConfigError, match="truncation"):
        evaluation.evaluate(paper, {"z": policies.ZeroInput(1)}, n_seeds=1, horizon=5, seed=0,
                          x0="prior", **{**EVAL, "truncation": -1.0})
    with pytest.raises(ConfigError, match="eval.posterior"):
        evaluation.evaluate(paper, {"z": policies.ZeroInput(1)}, n_seeds=1, horizon=5, seed=0,
                          x0="prior", **{**EVAL, "posterior": "kalman"})
    with pytest.raises(ConfigError, match="eval.particles"):
        evaluation.evaluate(paper, {"z": policies.ZeroInput(1)}, n_seeds=1, horizon=5, seed=0,
                          x0="prior", **{**EVAL, "posterior": "pf", "particles": 0})
    with pytest.raises(ConfigError, match="filter: expected a deepksoc filter object, got 'ekf'"):
        evaluation.evaluate(paper, {"z": policies.ZeroInput(1)}, n_seeds=1, horizon=5, seed=0,
                          x0="prior", **{**EVAL, "filter": "ekf"})


def _dmd_with_gain(tmp_path, paper):
    g = torch.Generator().manual_seed(0)
    mean0, cov0, u = simulate.sample_ce_inputs(
        paper, 20, 50, input_signal=simulate.GaussianInput(std=0.5, mean=0.0),
        initial_mean=simulate.GaussianMean(std=2.0, mean=0.0),
        initial_cov=simulate.DiagUniformCov(low=0.1, high=1.0),
        generator=g)
    r = simulate.rollout(paper, mean0, cov0, u)
    model = fit_dmd(r.eta, r.u)
    path = models.save_model(model, tmp_path / "dmd.pt")
    res = design.lifted_gain(model, COST, discount=None)
    models.save_gain(models.gain_path_for(path), res.K, res.P, res.report, COST.record(),
                     {"discount": None}, path)
    return model, res, path


def test_policies_load_from_files(tmp_path, paper):
    model, res, path = _dmd_with_gain(tmp_path, paper)
    in_memory = policies.SOCLQR(model, res.K)
    mean = torch.randn(5, 3, dtype=torch.float64)
    cov = torch.eye(3, dtype=torch.float64).repeat(5, 1, 1)
    for loaded in (policies.load(path), policies.load(models.gain_path_for(path))):
        torch.testing.assert_close(loaded(mean, cov), in_memory(mean, cov))
        assert loaded.cost == COST and loaded.objective.cost == COST


def test_gain_for_another_model_is_refused(tmp_path, paper):
    _, _, path = _dmd_with_gain(tmp_path, paper)
    other = tmp_path / "other"
    other.mkdir()
    _, _, path2 = _dmd_with_gain(other, paper)
    # pair model 1 with model 2's gain after tampering with model 1's weights
    model = models.load_model(path)
    model._A[0, 0] += 1e-3
    models.save_model(model, path)
    with pytest.raises(ModelFileError, match="designed for another model"):
        policies.load(path)
    with pytest.raises(ModelFileError, match="no such model"):
        policies.load(tmp_path / "nope.pt")
    models.save_model(model, tmp_path / "gainless.pt")
    with pytest.raises(ModelFileError, match="no gain beside.*model_path="):
        policies.load(tmp_path / "gainless.pt")


def test_policy_refuses_a_state_of_the_wrong_size(tmp_path, paper):
    model, res, _ = _dmd_with_gain(tmp_path, paper)
    with pytest.raises(ShapeError, match="state dimension 2"):
        policies.SOCLQR(model, res.K)(torch.zeros(1, 2), torch.eye(2)[None])
    with pytest.raises(ShapeError, match="gain K"):
        policies.SOCLQR(model, res.K[:, :-1])


def test_figures_say_what_they_plot(paper):
    """Read the labels back from the figures and check them against the data plotted."""
    K = design.ce_gain(paper, COST).K
    ev = evaluation.evaluate(paper, {"ce_lqr": policies.CELQR(K, COST)}, n_seeds=1, horizon=15, seed=0,
                           x0="prior", **EVAL)
    tr = ev.traces["ce_lqr"]
    top, bottom = evaluation.figure3(ev, threshold=3.0).axes
    assert "x^i_{k|k}" in top.get_ylabel() and "filtered" in top.get_ylabel()
    np.testing.assert_allclose(top.lines[0].get_ydata(), tr["mean_filt"][0].sum(-1))
    assert "Sigma_{k|k-1}" in bottom.get_ylabel()
    np.testing.assert_allclose(bottom.lines[0].get_ydata(), tr["trace_cov"][0])
    (ax,) = evaluation.figure4(ev).axes
    true, estimate = ax.get_legend().get_texts()
    assert "x^i_k" in true.get_text() and "x^i_{k|k-1}" in estimate.get_text()
    np.testing.assert_allclose(ax.lines[0].get_ydata(), tr["x"][0].sum(-1))
    np.testing.assert_allclose(ax.lines[1].get_ydata(), tr["mean"][0].sum(-1))


def test_consistency_metrics_match_their_definitions():
    """NEES, NIS and error-to-trace against a hand computation on one run (2 states, 1 output)."""
    sys = LinearSystem(A=[[0.9, 0.2], [0.0, 0.7]], B=[[1.0], [0.5]], C=[[1.0, 0.3]],
                       process_cov=[[0.1, 0.02], [0.02, 0.1]], measurement_cov=[[0.2]])
    K = design.ce_gain(sys, COST).K
    noise = simulate.seed_noise(sys, [4], 25, truncation=None, x0="prior")
    run = simulate.closed_loop(sys, policies.CELQR(K, COST), noise)
    m = evaluation.run_metrics(sys, run, COST)
    x, mean, cov = run.x[0], run.mean[0], run.cov[0]
    C, V = sys.C, sys.measurement_cov
    nees = nis = err = tr = 0.0
    for k in range(25):
        e = mean[k] - x[k]
        nees += float(e @ torch.linalg.solve(cov[k], e))
        y = C @ x[k] + noise.v[k, :, 0]  # what the filter received
        nu = y - C @ mean[k]
        nis += float(nu @ torch.linalg.solve(C @ cov[k] @ C.T + V, nu))
        err += float(e @ e)
        tr += float(torch.trace(cov[k]))
    torch.testing.assert_close(run.y[0], (x[:25] @ C.T) + noise.v[:, :, 0])
    assert float(m["nees"][0]) == pytest.approx(nees / 25, rel=1e-10)
    assert float(m["nis"][0]) == pytest.approx(nis / 25, rel=1e-10)
    assert float(m["error_to_trace"][0]) == pytest.approx(err / tr, rel=1e-12)


@pytest.mark.slow  # 300 seeds x 200 steps: a statistical oracle
def test_the_exact_kalman_filter_is_consistent():
    """On a linear plant the eKF is the Kalman filter: E[NEES] = n, E[NIS] = p, error ≈ trace."""
    sys = LinearSystem(A=[[0.9, 0.2], [0.0, 0.7]], B=[[1.0], [0.5]], C=[[1.0, 0.3]],
                       process_cov=[[0.1, 0.02], [0.02, 0.1]], measurement_cov=[[0.2]])
    ev = evaluation.evaluate(sys, {"ce": policies.CELQR(design.ce_gain(sys, COST).K, COST)}, n_seeds=300,
                           horizon=200, seed=0, x0="prior", **EVAL)
    for metric, expected in (("nees", 2.0), ("nis", 1.0), ("error_to_trace", 1.0)):
        v = ev.column("ce", metric)
        assert abs(v.mean() - expected) < 5 * v.std(ddof=1) / np.sqrt(v.size) + 0.01, metric
    lo, hi = evaluation.chi2_band(2, 300 * 200)
    assert lo < 2 < hi and hi - lo < 0.05


def test_chi2_band_is_the_distribution_of_a_mean():
    """Means of K independent χ²(d) draws fall in the band 95% of the time."""
    rng = np.random.default_rng(0)
    lo, hi = evaluation.chi2_band(3, 50)
    means = rng.chisquare(3, size=(4000, 50)).mean(1)
    assert 0.93 < np.mean((means >= lo) & (means <= hi)) < 0.97


def test_tuned_soc_lqr_designs_each_model_at_the_weight_its_validation_seeds_chose(tmp_path, paper):
    model, _, _ = _dmd_with_gain(tmp_path, paper)
    grid = (0.5, 2.0)
    settings = {"x0": "prior", **{k: v for k, v in EVAL.items() if k not in ("cost", "filter")}}
    chosen = {}
    pols = evaluation.tuned_soc_lqr(paper, EVAL["filter"], {"dmd": model}, COST, settings,
                                  n_seeds=3, horizon=20, grid=grid, chosen=chosen)
    w, medians = chosen[("eKF", "dmd")]
    assert set(medians) == set(grid) and medians[w] == min(medians.values())
    assert (w, medians) == evaluation.tune_weight(paper, EVAL["filter"], model, COST, settings,
                                                n_seeds=3, horizon=20, grid=grid)
    assert list(pols) == ["soc_lqr_dmd"] and pols["soc_lqr_dmd"].cost.uncertainty_weight == w
    torch.testing.assert_close(
        pols["soc_lqr_dmd"].K,
        policies.soc_lqr(model, COST.replace(uncertainty_weight=w)).K, rtol=0, atol=0)
    assert "| eKF | dmd |" in evaluation.tuning.weight_table(chosen, grid)


def test_a_tuned_value_whose_design_fails_is_left_out_and_all_failing_is_raised(paper):
    """tune: a value whose policy cannot be designed scores +inf (never chosen); where every
    value fails the design's own error is raised, not a tuning of nothing."""
    from deepksoc.errors import UnstabilisableError

    settings = {"x0": "prior", **{k: v for k, v in EVAL.items() if k not in ("cost", "filter")}}
    ce = policies.build({"_target_": "deepksoc.policies.CELQR.from_plant"}, system=paper,
                        filter=EVAL["filter"], cost=COST)

    def make(v):
        if v > 1:
            raise UnstabilisableError(f"no design at {v}")
        return ce

    value, scores = evaluation.tuning.tune(paper, EVAL["filter"], make, COST, settings,
                                           grid=[0.5, 2.0], n_seeds=2, horizon=5)
    assert value == 0.5 and scores[2.0] == math.inf and math.isfinite(scores[0.5])
    with pytest.raises(UnstabilisableError, match="no design at 4"):
        evaluation.tuning.tune(paper, EVAL["filter"], make, COST, settings, grid=[3.0, 4.0],
                               n_seeds=2, horizon=5)


@pytest.mark.parametrize("q", [1, 2, 3, 4, 5])
def test_the_mahalanobis_norm_agrees_with_lapacks_and_marks_what_is_not_positive_definite(q):
    from deepksoc.evaluation import metrics

    g = torch.Generator().manual_seed(q)
    A = torch.randn(200, q, q, generator=g, dtype=torch.float64)
    M = A @ A.transpose(-1, -2) + 0.1 * torch.eye(q, dtype=torch.float64)
    v = torch.randn(200, q, generator=g, dtype=torch.float64)
    M[7] = -M[7]  # negative definite
    M[9, 0, 0] = float("nan")
    got = metrics._mahalanobis(v, M)
    want = (v[..., None, :] @ torch.linalg.solve(M, v[..., None]))[..., 0, 0]
    ok = torch.ones(200, dtype=torch.bool)
    ok[[7, 9]] = False
    torch.testing.assert_close(got[ok], want[ok], rtol=1e-10, atol=0)
    assert bool(torch.isnan(got[~ok]).all())


def test_a_tie_of_infinite_means_goes_to_fewer_divergences_then_to_the_common_seeds():
    nan = float("nan")
    costs = {0.3: np.array([1.0, nan, nan, 2.0]), 1.0: np.array([1.0, nan, 3.0, 2.0]),
             3.0: np.array([0.5, nan, 4.0, 1.5])}
    best, scores = evaluation.tuning.best_value(costs, statistic=np.mean, diverged=np.inf)
    assert all(s == math.inf for s in scores.values())
    # 1.0 and 3.0 diverge on one seed each (0.3 on two); on the seeds all three finish (0, 3)
    # 3.0 is the cheaper: (0.5 + 1.5)/2 against (1 + 2)/2
    assert best == 3.0
    # finite means are compared as they are
    assert evaluation.tuning.best_value({1: np.array([1.0, 2.0]), 2: np.array([0.5, 2.0])},
                                        statistic=np.mean)[0] == 2
