"""The README's comparison commands run end to end at tiny sizes (scripts/compare_models.py
--prediction-only, scripts/prediction_floor.py), and the errors they print agree with an
independent computation: the held-out set redrawn from the dataset's recorded recipe and the
models stepped by hand, Ψ_{k+1} = AΨ_k + Bu_k."""

import logging
import re
import runpy
import sys
from pathlib import Path

import pytest
import torch

from deepksoc import config, filters, models, simulate, systems
from deepksoc import data as datasets

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


@pytest.fixture(scope="module")
def trained(artefacts):
    return artefacts.dataset, artefacts.deep["best"]


def _run(script, capsys, monkeypatch, *args):
    """``python scripts/<script> ARGS`` in this process (Python puts a script's folder first on
    its path: its sibling scripts/_common.py is found)."""
    monkeypatch.setattr(sys, "argv", [str(SCRIPTS / script), *map(str, args)])
    monkeypatch.syspath_prepend(str(SCRIPTS))
    capsys.readouterr()
    runpy.run_path(str(SCRIPTS / script), run_name="__main__")
    return capsys.readouterr().out


def _row(text, *cells):
    """The numbers of the table row that starts with ``cells``, after them."""
    prefix = "| " + " | ".join(map(str, cells)) + " |"
    line = next(ln for ln in text.splitlines() if ln.startswith(prefix))
    return [float(v) for v in re.findall(r"\d+\.\d+", line[len(prefix):])]


def _by_hand(model, eta, u, std, H):
    """RMS over steps 1..H of the normalised η error, the latent stepped one product at a time."""
    psi = model.encode(eta[:, 0])
    errs = []
    with torch.no_grad():
        for k in range(H):
            psi = psi @ model.A.T + u[:, k] @ model.B.T
            errs.append((((psi[:, : model.eta_dim] - eta[:, k + 1]) / std) ** 2).mean())
    return float(torch.stack(errs).mean().sqrt())


@pytest.mark.slow  # the session's deep checkpoint and two scripts
def test_prediction_tables_agree_with_an_independent_computation(trained, capsys, monkeypatch):
    data, ckpt = trained
    cmp = _run("compare_models.py", capsys, monkeypatch, "--ckpt", ckpt, "--data", data,
               "--prediction-only", "--heldout", 60)
    floor = _run("prediction_floor.py", capsys, monkeypatch, "--ckpt", ckpt, "--data", data,
                 "--fit-traj", 400, "--heldout", 60)
    # the held-out set: the same recipe as the dataset's, drawn here from its own settings
    ds = datasets.load(data)
    system = systems.build("paper")
    d = ds.meta["data"]
    assert d["name"] == "many" and d["seed"] == 0
    g = torch.Generator().manual_seed(1)
    mean0, cov0, u = simulate.sample_ce_inputs(
        system, 60, 60, input_signal=config.build("data/many.input"),
        initial_mean=config.build("data/many.initial_mean"),
        initial_cov=config.build("data/many.initial_cov"), generator=g)
    held = simulate.rollout(system, mean0, cov0, u, filter=filters.EKF(), compile=False)
    deep = models.load_model(ckpt)
    dmd = config.build("model/dmd")(ds.eta, ds.u)
    for H in (10, 30, 50):
        want = [_by_hand(dmd, held.eta, held.u, deep.eta_std, H),
                _by_hand(deep, held.eta, held.u, deep.eta_std, H)]
        dmd_error, deep_error, ratio = _row(cmp, "× 1", H)
        assert [dmd_error, deep_error] == pytest.approx(want, abs=1e-4), H
        assert ratio == pytest.approx(want[1] / want[0], abs=0.006), H
    assert _row(floor, "DMD")[0::2] == pytest.approx(
        [_by_hand(dmd, held.eta, held.u, deep.eta_std, H) for H in (10, 30, 50)], abs=1e-4)
    assert "floor, linear in u" in floor and "floor, state-dependent input" in floor


@pytest.fixture(scope="module")
def comparison_dir(tmp_path_factory):
    """One working folder for both comparison scripts: the controllers' script reuses the
    models and searches the systems' script made there (outputs/compare/<system>/<filter>)."""
    return tmp_path_factory.mktemp("compare")


TINY = ["--filters", "ekf", "--seeds", "3", "--val-seeds", "2", "--deep-epochs", "1",
        "--search-epochs", "1", "--particles", "20", "--n-traj", "20"]


@pytest.mark.slow
def test_compare_systems_runs_every_controller_and_a_rerun_reuses_its_steps(comparison_dir, capsys,
                                                                            monkeypatch):
    """scripts/compare_systems.py at tiny sizes: one row per controller, and a rerun (what a
    killed comparison does) reuses every finished step and prints the same tables."""
    monkeypatch.chdir(comparison_dir)
    args = ["--system", "light_dark", *TINY, "--weights", "0.5", "1"]
    first = _run("compare_systems.py", capsys, monkeypatch, *args)
    for policy in ("ce_lqr", "soc_lqr_dmd", "soc_lqr_deep", "search_affine", "search_mlp",
                   "full_information"):
        assert re.search(rf"\| eKF \| {policy} \| \d", first), policy
    made = {p: p.stat().st_mtime_ns for p in (comparison_dir / "outputs").rglob("*.ckpt")}
    second = _run("compare_systems.py", capsys, monkeypatch, *args)
    assert {p: p.stat().st_mtime_ns for p in (comparison_dir / "outputs").rglob("*.ckpt")} == made
    table = lambda out: out[out.index("## light_dark: 3 seeds"):]  # noqa: E731
    assert table(second) == table(first)


@pytest.mark.slow
def test_compare_controllers_tables_every_controller_and_a_rerun_reuses_its_runs(comparison_dir, capsys,
                                                                                 monkeypatch):
    """scripts/compare_controllers.py at tiny sizes: a row per controller, the MPC and the
    policies beside it on its seeds, the paired table, the plot; a rerun reuses every run."""
    monkeypatch.chdir(comparison_dir)
    args = ["--systems", "light_dark", *TINY, "--weights", "1", "--mpc-seeds", "2",
            "--mpc-steps", "3", "--mpc", "policy.mpc.horizon=2", "policy.mpc.iterations=1",
            "policy.mpc.compile=false",
            "--out", comparison_dir / "ctl", "--models", comparison_dir / "outputs" / "compare"]
    first = _run("compare_controllers.py", capsys, monkeypatch, *args)
    for policy in ("ce_lqr", "soc_lqr_dmd", "soc_lqr_deep", "search_affine", "search_mlp",
                   "full_information", r"ce_lqr \(MPC's seeds\)", "mpc"):
        assert re.search(rf"\| light_dark \| eKF \| {policy} \| \d+ × \d+ \| \d", first), policy
    assert re.search(r"\| light_dark \| eKF \| soc_lqr_dmd \| [+-]", first)  # the paired row
    assert (comparison_dir / "ctl" / "controllers.png").stat().st_size > 0  # under --out by default
    runs = {p: p.stat().st_mtime_ns for p in (comparison_dir / "ctl").rglob("*.json")}
    assert len(runs) == 2 and not (comparison_dir / "ctl" / "models").exists()  # --models reused
    second = _run("compare_controllers.py", capsys, monkeypatch, *args)
    assert {p: p.stat().st_mtime_ns for p in (comparison_dir / "ctl").rglob("*.json")} == runs
    table = lambda out: out[out.index("## Controllers compared"):]  # noqa: E731
    assert table(second) == table(first)


def test_paired_rows_prints_the_per_seed_difference_of_two_saved_rows(tmp_path, capsys, monkeypatch):
    """Two rows saved as a benchmark saves them (one file each): b costs a + 1 on every seed but
    one, where a is dearer by 3 — the mean difference is known, and so is the share lower."""
    from deepksoc import evaluation
    from deepksoc.evaluation.monte_carlo import Evaluation

    folder = tmp_path / "ekf"
    a = [1.0 + k for k in range(10)]  # whole numbers: the differences are exact (ties are ties)
    b = [x + 1.0 for x in a[:-1]] + [a[-1] - 3.0]
    for name, costs in (("a", a), ("b", b)):
        rows = [{"policy": name, "seed": k, "realised_cost": c} for k, c in enumerate(costs)]
        evaluation.save_evaluation(Evaluation(rows=rows, diverged={name: []}), folder / f"{name}.json")
    out = _run("paired_rows.py", capsys, monkeypatch, tmp_path, "a:b")
    line = next(ln for ln in out.splitlines() if ln.startswith("| ekf | a − b |"))
    assert f"{(9 * -1.0 + 3.0) / 10:+.4g} [" in line and line.rstrip().endswith("| 10 | 90.0% |")
    # b − a is +1 on nine seeds and −3 on the last: the two largest are seeds 0 and 1 (ties in
    # seed order), 2 of the summed 6; a − b sums below 0, so it has no gap to share
    out = _run("paired_rows.py", capsys, monkeypatch, tmp_path, "--worst", "2", "b:a", "a:b")
    line = next(ln for ln in out.splitlines() if ln.startswith("| ekf | b − a |"))
    assert line.rstrip().endswith("| 0: +1, 1: +1 | 33% |")
    line = next(ln for ln in out.splitlines() if ln.startswith("| ekf | a − b |"))
    assert line.rstrip().endswith("| 9: +3, 0: -1 | – |")
    with pytest.raises(SystemExit, match=r"holds both rows of a:c"):  # a row no folder has
        _run("paired_rows.py", capsys, monkeypatch, tmp_path, "a:b", "a:c")


def test_best_rows_compares_each_sides_lowest_mean_by_its_interval(tmp_path, capsys, monkeypatch):
    """Two filters of one table: with the eKF the new row's interval lies above the existing
    one's (worse), with the UKF the intervals overlap (no); the DP, lower than both, is on
    neither side, and a row with no seeds is no one's best."""
    import csv

    def row(name, filt, mean, low, high, seeds="100", diverged="0.0"):
        return {"controller": name, "filter": filt, "n_seeds": seeds, "mean_realised": mean,
                "ci_low": low, "ci_high": high, "diverged": diverged}

    rows = [row("ce_lqr", "ekf", 2.0, 1.9, 2.1), row("search_mlp", "ekf", 1.5, 1.4, 1.6),
            row("belief_ilqg", "ekf", 1.8, 1.7, 1.9, diverged="0.02"), row("dp", "ekf", 1.0, 0.9, 1.1),
            row("lookahead_lifted", "ekf", "", "", "", seeds="0"),
            row("ce_lqr", "ukf", 2.0, 1.9, 2.1), row("belief_ilqg", "ukf", 2.05, 1.95, 2.2)]
    (tmp_path / "p").mkdir()
    with open(tmp_path / "p" / "summary.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    out = _run("best_rows.py", capsys, monkeypatch, tmp_path, "p")
    assert ("| p | ekf | `search_mlp` 1.5 [1.4, 1.6] (100) | `belief_ilqg` 1.8 [1.7, 1.9] (100) | "
            "worse | belief_ilqg 2.0% |") in out
    assert ("| p | ukf | `ce_lqr` 2 [1.9, 2.1] (100) | `belief_ilqg` 2.05 [1.95, 2.2] (100) | "
            "no | none |") in out
    with pytest.raises(SystemExit, match=r"no row of the new controllers \(belief_ilgq\)"):
        _run("best_rows.py", capsys, monkeypatch, tmp_path, "p", "--new", "belief_ilgq")


def _exits(script, capsys, monkeypatch, *args) -> tuple[int, str]:
    """A script that ends with sys.exit(main()): its exit status and what it printed."""
    with pytest.raises(SystemExit) as done:
        _run(script, capsys, monkeypatch, *args)
    return done.value.code, capsys.readouterr().out


@pytest.mark.slow  # two tiny trainings, each evaluated
def test_the_cuda_check_runs_its_logic_on_the_cpu_and_passes(tmp_path, capsys, monkeypatch):
    status, out = _exits("check_cuda.py", capsys, monkeypatch, "--device", "cpu", "--epochs", "1",
                         "--n-traj", "32", "--out", tmp_path)
    rows = [ln for ln in out.splitlines() if ln.startswith("| cpu |")]
    assert status == 0 and "check_cuda: passed" in out
    assert len(rows) == 2 and rows[0].split("|")[4:] == rows[1].split("|")[4:]  # same numbers


def test_the_cuda_check_on_a_cuda_device(tmp_path, capsys, monkeypatch):
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device: scripts/check_cuda.py runs where the device tool lends a GPU")
    status, out = _exits("check_cuda.py", capsys, monkeypatch, "--out", tmp_path)
    assert status == 0 and "check_cuda: passed" in out, out


@pytest.mark.slow  # a small adp fit, a DMD fit and three controllers timed
def test_the_online_compute_table_times_each_controller_against_its_target(capsys, monkeypatch):
    before = torch.get_num_threads()
    out = _run("bench_online.py", capsys, monkeypatch, "--batch", 6, "--repeats", 1)
    assert torch.get_num_threads() == before  # the benchmark's thread count was the calls' only
    for name, target in [("adp", "1e-04"), ("lookahead_lifted", "1e-04"), ("belief_ilqg", "1e-03")]:
        line = next(ln for ln in out.splitlines() if ln.startswith(f"| {name} |"))
        per_trajectory = float(line.split("|")[3])
        assert per_trajectory > 0 and f"≤ {target}:" in line
    assert "6 beliefs batched" in out


def test_the_online_compute_times_the_option_the_benchmark_builds_for_the_problem():
    from deepksoc.pipeline import compose
    from deepksoc.pipeline.problem import Problem

    bench_online = runpy.run_path(str(SCRIPTS / "bench_online.py"))
    spec = compose("benchmark", ["benchmark=unknown_gain"]).benchmark
    built = bench_online["controller"](Problem.from_spec(spec, filter="ekf"), spec,
                                       "belief_ilqg", Path("unused"))
    # the unknown gain's row is conf/policy/belief_ilqg_ddp.yaml, not belief_ilqg.yaml's default
    assert built.second_order
    assert bench_online["option"](spec, "adp") == "adp"  # a controller the problem does not map
    # every fitted value's lookahead is timed on a small fit, against adp's target
    grids = compose("benchmark", ["benchmark=astrom_helmersson_b05"]).benchmark
    problem = Problem.from_spec(grids, filter="ekf")
    assert [bench_online["fitted"](problem, grids, name) for name in (
        "adp", "adp_grid", "adp_standardised", "lookahead_lifted", "belief_ilqg")] == [
        True, True, True, False, False]


def test_the_riccati_table_times_both_solves_on_the_same_pairs_and_names_the_path_taken(
        capsys, monkeypatch):
    from deepksoc.design import batched

    out = _run("bench_riccati.py", capsys, monkeypatch, "--dims", 2, 4, "--batch", 6,
               "--repeats", 1)
    for n in (2, 4):
        line = next(ln for ln in out.splitlines() if ln.startswith(f"| {n} |"))
        cold, warm, ratio = (float(v) for v in line.split("|")[2:5])
        assert cold > 0 and warm > 0 and ratio > 0
        path = "Newton–Kleinman" if n <= batched.NEWTON_MAX_DIM else "doubling"
        assert f"| {path} |" in line
        assert float(line.split("|")[6]) < 1e-9  # both the same solution
        check = [ln for ln in out.splitlines() if ln.startswith(f"| {n} |")][1]  # the second table
        assert check.rstrip().endswith("| True |") and " of 6 |" in check


def test_the_fit_table_fits_with_the_settings_it_is_given(capsys, monkeypatch, caplog):
    caplog.set_level(logging.INFO, logger="deepksoc.policies.adp")
    out = _run("bench_adp_fit.py", capsys, monkeypatch, "--problems", "astrom_helmersson_b05",
               "--controllers", "adp", "--seeds", 2, "--filter", "ukf", "--set", "rounds=1",
               "explore.runs=3", "explore.scales=[1.0]", "spread=0")
    assert "filter ukf; settings: rounds=1, explore.runs=3, explore.scales=[1.0], spread=0" in out
    assert "| astrom_helmersson_b05 | adp | adp |" in out
    assert any("round 1 of 1 fitted" in r.getMessage() for r in caplog.records)
    with pytest.raises(SystemExit):
        _run("bench_adp_fit.py", capsys, monkeypatch, "--set", "rounds")
