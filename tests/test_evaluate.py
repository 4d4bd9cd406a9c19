import csv

import numpy as np
import pytest
import scipy.linalg
import torch

from deepksoc import design, evaluate, models, policies, simulate
from deepksoc.errors import ConfigError, ModelFileError, ShapeError
from deepksoc.systems import LinearSystem


def _lqg_system():
    return LinearSystem(A=[[1.1, 0.2], [0.0, 0.9]], B=[[0.0], [1.0]], C=[[1.0, 0.0], [0.0, 1.0]],
                        process_cov=[[0.1, 0.0], [0.0, 0.1]],
                        measurement_cov=[[0.01, 0.0], [0.0, 0.01]], name="lqg")


def test_ce_lqr_cost_agrees_with_lqg_theory():
    sys = _lqg_system()
    A, B, W, V = (t.numpy() for t in (sys.A, sys.B, sys.process_cov, sys.measurement_cov))
    res = design.ce_gain(sys)
    K = res.K.numpy()
    P = scipy.linalg.solve_discrete_are(A, B, np.eye(2), np.eye(1))
    S = np.eye(1) + B.T @ P @ B
    Sigma = scipy.linalg.solve_discrete_are(A.T, np.eye(2), W, V)  # steady Σ_{k|k-1}
    # u = −K x̂ with x = x̂ + e: average cost = tr(PW) + E[eᵀKᵀSKe] = tr(PW) + tr(KᵀSKΣ)
    theory = np.trace(P @ W) + np.trace(K.T @ S @ K @ Sigma)
    floor = np.trace(P @ W)
    ev = evaluate.evaluate(sys, {"ce": policies.CELQR(res.K),
                                 "full": policies.FullInformationLQR(res.K)},
                           n_seeds=200, horizon=2000, seed=0)
    for name, target in (("ce", theory), ("full", floor)):
        v = ev.column(name, "realised_cost")
        se = v.std(ddof=1) / np.sqrt(v.size)
        assert abs(v.mean() - target) < 4 * se + 0.01 * target, (name, v.mean(), target)
    # the estimation term is what separates them
    assert theory > floor


def test_common_random_numbers_identical_policies_identical_rows(paper):
    K = design.ce_gain(paper).K
    ev = evaluate.evaluate(paper, {"a": policies.CELQR(K), "b": policies.CELQR(K.clone())},
                           n_seeds=6, horizon=50, seed=3)
    rows_a = [{k: v for k, v in r.items() if k != "policy"} for r in ev.rows if r["policy"] == "a"]
    rows_b = [{k: v for k, v in r.items() if k != "policy"} for r in ev.rows if r["policy"] == "b"]
    assert rows_a == rows_b


def test_a_seed_does_not_depend_on_how_many_seeds_run(paper):
    K = design.ce_gain(paper).K
    few = evaluate.evaluate(paper, {"ce": policies.CELQR(K)}, n_seeds=2, horizon=40, seed=7)
    many = evaluate.evaluate(paper, {"ce": policies.CELQR(K)}, n_seeds=5, horizon=40, seed=7)
    assert few.rows == many.rows[:2]


def test_metrics_match_their_definitions(paper):
    K = design.ce_gain(paper).K
    noise = evaluate.seed_noise(paper, [0, 1], 30)
    run = simulate.closed_loop(paper, policies.CELQR(K), noise)
    Q, R = torch.eye(3, dtype=torch.float64), torch.eye(1, dtype=torch.float64)
    m = evaluate.run_metrics(paper, run, Q, R)
    x, u, mean, cov = run.x[0], run.u[0], run.mean[0], run.cov[0]
    N = 30
    realised = (sum(float(x[k] @ x[k] + u[k] @ u[k]) for k in range(N)) + float(x[N] @ x[N])) / N
    reference = sum(float(torch.trace(cov[k]) + u[k] @ u[k]) for k in range(N)) / N
    err = sum(float(((mean[k] - x[k]) ** 2).sum()) for k in range(N)) / N
    frac = sum(float(x[k].sum() >= 3) for k in range(N)) / N
    assert float(m["realised_cost"][0]) == pytest.approx(realised)
    assert float(m["reference_cost"][0]) == pytest.approx(reference)
    assert float(m["estimation_error"][0]) == pytest.approx(err)
    assert float(m["estimation_error_per_entry"][0]) == pytest.approx(err / 3)
    assert float(m["frac_observable"][0]) == pytest.approx(frac)


def test_diverged_seeds_are_reported_not_folded_into_medians():
    sys = LinearSystem(A=[[2.0]], B=[[1.0]], C=[[1.0]], process_cov=[[0.01]],
                       measurement_cov=[[0.01]])
    ev = evaluate.evaluate(sys, {"zero": policies.ZeroInput(1)}, n_seeds=3, horizon=1500)
    assert ev.diverged["zero"] == [0, 1, 2]
    assert np.isnan(ev.column("zero", "realised_cost")).all()
    table = evaluate.summary_table(ev)
    assert "3/3" in table and "–" in table


def test_results_files(tmp_path, paper):
    K = design.ce_gain(paper).K
    ev = evaluate.evaluate(paper, {"ce_lqr": policies.CELQR(K), "zero": policies.ZeroInput(1)},
                           n_seeds=4, horizon=30)
    paths = evaluate.write_results(ev, tmp_path, threshold=3.0)
    with open(paths["results"]) as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0].keys()) == evaluate.COLUMNS
    assert len(rows) == 8 and {r["policy"] for r in rows} == {"ce_lqr", "zero"}
    assert paths["fig3"].stat().st_size > 1000 and paths["fig4"].stat().st_size > 1000
    assert "ce_lqr" in paths["summary"].read_text()
    assert not list(tmp_path.glob(".*part"))


def test_bootstrap_interval_contains_the_median():
    v = np.random.default_rng(0).standard_normal(101)
    med, lo, hi = evaluate.bootstrap_median(v)
    assert lo <= med <= hi and med == pytest.approx(np.median(v))
    assert np.isnan(evaluate.bootstrap_median(np.array([np.nan]))[0])


def test_bad_evaluation_settings_are_refused(paper):
    with pytest.raises(ConfigError, match="n_seeds"):
        evaluate.evaluate(paper, {"z": policies.ZeroInput(1)}, n_seeds=0, horizon=5)
    with pytest.raises(ConfigError, match="x0"):
        evaluate.evaluate(paper, {"z": policies.ZeroInput(1)}, n_seeds=1, horizon=5, x0="random")
    with pytest.raises(ConfigError, match="truncation"):
        evaluate.evaluate(paper, {"z": policies.ZeroInput(1)}, n_seeds=1, horizon=5,
                          truncation=-1.0)


def _dmd_with_gain(tmp_path, paper):
    g = torch.Generator().manual_seed(0)
    mean0, cov0, u = simulate.sample_ce_inputs(
        paper, 20, 50, input_signal=simulate.GaussianInput(0.5),
        initial_mean=simulate.GaussianMean(2.0), initial_cov=simulate.DiagUniformCov(0.1, 1.0),
        generator=g)
    r = simulate.rollout(paper, mean0, cov0, u)
    model = models.fit_dmd(r.eta, r.u)
    path = models.save_model(model, tmp_path / "dmd.pt")
    res = design.design_lifted(model, "paper")
    models.save_gain(models.gain_path_for(path), res.K, res.report, {"weighting": "paper"}, path)
    return model, res, path


def test_policies_load_from_files(tmp_path, paper):
    model, res, path = _dmd_with_gain(tmp_path, paper)
    in_memory = policies.SOCLQR(model, res.K)
    mean = torch.randn(5, 3, dtype=torch.float64)
    cov = torch.eye(3, dtype=torch.float64).repeat(5, 1, 1)
    for loaded in (policies.load(path), policies.load(models.gain_path_for(path))):
        torch.testing.assert_close(loaded(mean, cov), in_memory(mean, cov))
        assert loaded.design["weighting"] == "paper"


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
