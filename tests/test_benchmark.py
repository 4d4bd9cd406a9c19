"""The benchmark entry point: `recovered` and the summary on hand-made evaluations, the problems'
refusals by name, a reference-controller run end to end, and a killed run resumed."""

import csv
import json
import math
import os
import signal
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from deepksoc import benchmark, evaluation, streams
from deepksoc.errors import ConfigError
from deepksoc.evaluation import Evaluation
from deepksoc.pipeline import compose
from deepksoc.pipeline.problem import Problem


def test_recovered_is_zero_at_ce_one_at_full_information_and_undefined_without_a_gap():
    assert benchmark.recovered(2.0, 2.0, 1.0) == 0.0
    assert benchmark.recovered(2.0, 1.0, 1.0) == 1.0
    assert benchmark.recovered(3.0, 2.5, 1.0) == 0.25
    assert benchmark.recovered(2.0, 3.0, 1.0) == -1.0  # worse than CE
    assert math.isnan(benchmark.recovered(1.0, 0.5, 1.0))  # CE at the floor: nothing to recover
    assert math.isnan(benchmark.recovered(2.0, float("nan"), 1.0))


def _ev(policy, costs, compute=1e-6):
    rows = [{"policy": policy, "filter": "ekf", "seed": 10_000 + i, "realised_cost": c,
             "online_compute": compute} for i, c in enumerate(costs)]
    return Evaluation(rows=rows, diverged={policy: []})


def test_the_summary_of_a_hand_made_table():
    """Means over the seeds that did not diverge; recovered on the controller's own seeds (the
    MPC's are the first of the others')."""
    evaluations = {("ekf", "ce_lqr"): _ev("ce_lqr", [3.0, 5.0, 4.0, 4.0]),
                   ("ekf", "full_information"): _ev("full_information", [1.0, 1.0, 2.0, 2.0]),
                   ("ekf", "dual"): _ev("dual", [2.0, np.nan, 3.0, 3.0], compute=2e-6),
                   ("ekf", "mpc"): _ev("mpc", [2.0, 2.0])}
    rows = {r["controller"]: r for r in benchmark.summary_rows(evaluations)}
    assert set(rows["dual"]) == set(benchmark.COLUMNS)
    d = rows["dual"]
    assert (d["n_seeds"], d["mean_realised"], d["median_realised"]) == (4, pytest.approx(8 / 3), 3.0)
    assert d["diverged"] == 0.25 and d["online_compute"] == 2e-6
    assert d["ci_low"] <= d["mean_realised"] <= d["ci_high"]
    assert d["recovered"] == pytest.approx((4.0 - 8 / 3) / (4.0 - 1.5))
    # the MPC's two seeds: CE 4.0 and full information 1.0 on them
    assert rows["mpc"]["recovered"] == pytest.approx((4.0 - 2.0) / (4.0 - 1.0))
    assert rows["ce_lqr"]["recovered"] == 0.0 and rows["full_information"]["recovered"] == 1.0


def test_a_controller_whose_every_seed_diverged_reads_as_such_not_as_numbers():
    evaluations = {("ekf", "ce_lqr"): _ev("ce_lqr", [3.0, 5.0]),
                   ("ekf", "full_information"): _ev("full_information", [1.0, 1.0]),
                   ("ekf", "lost"): _ev("lost", [np.nan, np.nan], compute=np.nan)}
    rows = benchmark.summary_rows(evaluations)
    lost = next(r for r in rows if r["controller"] == "lost")
    assert lost["diverged"] == 1.0
    assert all(math.isnan(lost[k]) for k in ("mean_realised", "median_realised", "recovered"))
    spec = SimpleNamespace(name="p", description="a problem", timing="predicted", floor=None)
    table = benchmark.markdown(spec, rows).splitlines()
    assert next(line for line in table if line.startswith("| lost |")) == (
        "| lost | ekf | 2 | – | – | – | – | 1.000 | – | – | – | 1 | – |")
    assert table[-1] == "–: every seed diverged (no cost to average)."
    assert "nan" not in "\n".join(table)


def test_recovered_is_paired_over_the_controllers_own_seeds_whatever_the_counts(caplog):
    """A controller that ran the first two seeds, one that ran two seeds in the middle and one
    that ran more seeds than CE: CE's and full information's means are over the same seeds as
    the controller's; seeds CE did not run are left out of all three, and that is said."""
    def ev(policy, seeds, costs):
        rows = [{"policy": policy, "filter": "ekf", "seed": s, "realised_cost": c,
                 "online_compute": 1e-6} for s, c in zip(seeds, costs, strict=True)]
        return Evaluation(rows=rows, diverged={policy: []})

    evaluations = {("ekf", "ce_lqr"): ev("ce_lqr", [0, 1, 2, 3], [3.0, 5.0, 4.0, 6.0]),
                   ("ekf", "full_information"): ev("full_information", [0, 1, 2, 3],
                                                   [1.0, 1.0, 2.0, 2.0]),
                   ("ekf", "first"): ev("first", [0, 1], [2.0, 2.0]),
                   ("ekf", "middle"): ev("middle", [1, 2], [2.0, 2.0]),
                   ("ekf", "more"): ev("more", [0, 1, 2, 3, 4, 5], [2.0] * 4 + [99.0, 99.0])}
    rows = {r["controller"]: r for r in benchmark.summary_rows(evaluations)}
    assert rows["first"]["recovered"] == pytest.approx((4.0 - 2.0) / (4.0 - 1.0))
    assert rows["middle"]["recovered"] == pytest.approx((4.5 - 2.0) / (4.5 - 1.5))
    assert rows["more"]["recovered"] == pytest.approx((4.5 - 2.0) / (4.5 - 1.5))
    assert rows["more"]["n_seeds"] == 6  # its own mean is over every seed it ran
    assert "more (ekf) ran 2 seeds that ce_lqr or full_information did not" in caplog.text


def test_a_subset_run_keeps_the_rows_it_did_not_touch_and_planners_never_outnumber_the_seeds(
        tmp_path, monkeypatch):
    """Two runs of one subset each into one problem folder: the table holds both subsets (the
    second run's rows replace only its own, CE's and full information's); a planner asked for
    more seeds than the others runs on the others' (``cautious`` made a planner here)."""
    monkeypatch.setattr(benchmark, "PLANNERS", ("cautious",))
    common = ["benchmark.n_seeds=6", "benchmark.mpc_seeds=50", "benchmark.filters=[ekf]",
              "benchmark.tuned={}"]
    out = tmp_path / "ah"
    first = benchmark.run(_spec("astrom_helmersson_b05", "benchmark.controllers=[cautious]",
                                *common), out)
    second = benchmark.run(_spec("astrom_helmersson_b05", "benchmark.controllers=[dual_ah]",
                                 *common), out)
    table = benchmark.read_rows(out / "summary.csv")
    assert [r["controller"] for r in table] == ["ce_lqr", "full_information", "dual_ah",
                                                "cautious"]
    assert table == second  # the run returns the problem's table
    assert table[3] == next(r for r in first if r["controller"] == "cautious")
    assert {r["n_seeds"] for r in table} == {6}
    assert all(len(r["settings"]) == benchmark.SETTINGS_DIGITS for r in table)
    assert {r["draws"] for r in table} == {streams.DRAWS}  # the evaluations' own record
    md = (out / "summary.md").read_text()
    assert "| cautious | ekf | 6 |" in md and "| dual_ah | ekf | 6 |" in md


def test_a_row_says_which_noise_draws_its_seeds_used_and_an_older_table_reads_as_draws_1(
        tmp_path):
    """The draws column comes from the evaluation's record (none recorded: draws 1, what every
    evaluation before the record was made with); a summary.csv written without the column (an
    older deepksoc) reads as draws 1."""
    now = _ev("ce_lqr", [3.0, 5.0])
    now.meta[streams.META_KEY] = streams.DRAWS
    rows = benchmark.summary_rows({("ekf", "ce_lqr"): now,
                                   ("ekf", "full_information"): _ev("full_information", [1.0, 1.0])})
    assert [r["draws"] for r in rows] == [streams.DRAWS, 1]
    older = [c for c in benchmark.COLUMNS if c not in ("seconds", "draws")]
    with open(tmp_path / "summary.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=older)
        writer.writeheader()
        writer.writerows({k: r[k] for k in older} for r in rows)
    back = benchmark.read_rows(tmp_path / "summary.csv")
    assert [r["draws"] for r in back] == [1, 1] and all(math.isnan(r["seconds"]) for r in back)


def _spec(name, *overrides):
    return compose("benchmark", [f"benchmark={name}", *overrides]).benchmark


def test_a_controller_that_does_not_apply_to_a_problem_is_refused_by_name():
    with pytest.raises(ConfigError, match="'dual_ah' does not apply to the problem 'paper'"):
        benchmark.chosen_controllers(_spec("paper", "benchmark.controllers=[dual_ah]"))
    with pytest.raises(ConfigError, match="'dp' does not apply to the problem 'unknown_gain'"):
        benchmark.chosen_controllers(_spec("unknown_gain", "benchmark.controllers=[dp]"))
    with pytest.raises(ConfigError, match="names no 'full_information' policy"):
        benchmark.chosen_controllers(_spec("paper", "~benchmark.policies.full_information"))
    # without deep epochs every controller but the deep models' applies
    every = benchmark.chosen_controllers(_spec("paper", "benchmark.deep_epochs=0"))
    assert "soc_lqr_dmd" in every and not {"soc_lqr_deep", "soc_deep_bilinear_sdre"} & set(every)
    # CE and full information run first, whatever the subset: recovered needs them
    assert benchmark.chosen_controllers(_spec("astrom_helmersson_b05",
                                              "benchmark.controllers=[dp]")) == [
        "ce_lqr", "full_information", "dp"]


def test_a_problem_may_run_fewer_filters_than_every_problems_default():
    """The unknown pole and gain run the eKF alone (their yaml says why: the UKF's CE data lose
    positive definiteness); the others both Gaussian filters."""
    assert list(_spec("astrom_helmersson_ab_b05").filters) == ["ekf"]
    assert list(_spec("astrom_helmersson_ab_b00").filters) == ["ekf"]
    assert list(_spec("astrom_helmersson_b05").filters) == ["ekf", "ukf"]


def test_an_unknown_benchmark_is_refused_with_the_problems_there_are():
    with pytest.raises(ConfigError, match="nope") as info:
        compose("benchmark", ["benchmark=nope"])
    assert "astrom_helmersson_b05" in str(info.value)


@pytest.mark.parametrize("bad", ["+benchmark.train.modle.latent_dim=4",
                                 "+benchmark.search.search.n_seedz=3"])
def test_a_setting_a_training_or_search_lacks_is_refused_before_any_evaluation(tmp_path, bad):
    """The deep trainings' and the searches' settings are composed for every filter before the
    first evaluation: a typo costs no reference row's minutes (the UKF's too: its method is
    built after the eKF's rows)."""
    spec = _spec("astrom_helmersson_b05", "benchmark.n_seeds=2",
                 "benchmark.controllers=[cautious,soc_lqr_deep,search_affine]", bad)
    with pytest.raises(ConfigError, match="modle|n_seedz"):
        benchmark.run(spec, tmp_path / "ah")
    assert not list((tmp_path / "ah").rglob("*.json"))


def _bench(tmp_path, *extra, env=None, filters="[ekf]"):
    return subprocess.run(
        [sys.executable, "-m", "deepksoc.benchmark", "benchmark=astrom_helmersson_b05",
         "benchmark.controllers=[cautious,dual_ah]", "benchmark.n_seeds=20",
         f"benchmark.filters={filters}", f"out_dir={tmp_path / 'ah'}", f"hydra.run.dir={tmp_path}",
         *extra], capture_output=True, text=True, timeout=300,
        env={**os.environ, **(env or {}), "OMP_NUM_THREADS": str(torch.get_num_threads())})


def _summary(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow  # three processes
def test_a_killed_benchmark_resumes_at_the_next_controller_with_the_same_summary(tmp_path):
    killed = _bench(tmp_path / "a", env={"DEEPKSOC_KILL_AT": "benchmark.ekf.full_information"})
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    done = sorted(p.name for p in (tmp_path / "a" / "ah" / "ekf").glob("*.json"))
    assert done == ["ce_lqr.json", "full_information.json"]
    assert not (tmp_path / "a" / "ah" / "summary.csv").exists()
    resumed = _bench(tmp_path / "a")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert (resumed.stdout + resumed.stderr).count("reusing the evaluation") == 2
    clean = _bench(tmp_path / "b")
    assert clean.returncode == 0, clean.stderr[-2000:]
    assert list((tmp_path / "b" / ".compose").glob("evaluate-*.pkl"))  # beside the problem's folder
    a, b = (_summary(tmp_path / x / "ah" / "summary.csv") for x in "ab")
    timed = ("online_compute", "seconds")  # timings: the only columns that may differ
    assert [{k: v for k, v in r.items() if k not in timed} for r in a] == [
        {k: v for k, v in r.items() if k not in timed} for r in b]
    first = json.loads((tmp_path / "a" / "ah" / "ekf" / "ce_lqr.json").read_text())["meta"]
    assert float(a[0]["seconds"]) == pytest.approx(first["seconds"])  # reused: its first run's
    assert all(float(r["seconds"]) > 0 for r in a + b)
    assert [r["controller"] for r in a] == ["ce_lqr", "full_information", "cautious",
                                                       "dual_ah"]
    assert list(a[0]) == list(benchmark.COLUMNS)
    assert (tmp_path / "a" / "ah" / "recovered.png").stat().st_size > 0
    assert "| dual_ah | ekf | 20 |" in (tmp_path / "a" / "ah" / "summary.md").read_text()


def test_the_workers_are_the_cores_at_the_thread_count_and_one_in_a_sweep(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    with monkeypatch.context() as m:
        m.setattr(torch, "get_num_threads", lambda: 1)
        assert benchmark.resolve_workers("auto") == 4
        assert benchmark.resolve_workers("auto", sweep=True) == 1
        m.setattr(torch, "get_num_threads", lambda: 3)
        assert benchmark.resolve_workers("auto") == 1  # two jobs of 3 threads: 6 > 4 cores
    assert benchmark.resolve_workers(3) == 3  # a count is the user's
    for bad in ("two", 0, True, 1.5, None):
        with pytest.raises(ConfigError, match=r"workers: a count of processes \(1 or more\) or "
                                              r"'auto', got"):
            benchmark.resolve_workers(bad)


def test_the_jobs_share_the_methods_models_and_start_the_slowest_first(tmp_path):
    """Per filter: the method's controllers one job, each tuned, fitted, planning or DP policy a
    job of its own, the closed-form laws one; untimed jobs by kind, then by the last run's
    seconds (the method's with its trainings), slowest first."""
    spec = _spec("astrom_helmersson_b05")
    problems = {f: Problem.from_spec(spec, filter=f) for f in ("ekf", "ukf")}
    names = ["ce_lqr", "full_information", "cautious", "dual_ah", "dp", "mpc", "adp",
             "soc_lqr_dmd", "soc_bilinear_sdre"]
    out = tmp_path / "ah"  # a problem's folder: the figures of others read tmp_path/*/summary.csv
    out.mkdir()
    planned = benchmark.jobs(spec, problems, names, out)
    assert [label for label, _, _ in planned] == [
        "ekf method", "ukf method", "ekf adp", "ukf adp", "ekf mpc", "ukf mpc", "ekf dp",
        "ukf dp", "ekf others", "ukf others"]
    assert {label: group for label, _, group in planned}["ekf others"] == [
        "ce_lqr", "full_information", "cautious", "dual_ah"]
    assert {label: group for label, _, group in planned}["ukf method"] == [
        "soc_lqr_dmd", "soc_bilinear_sdre"]
    rows = [{"controller": n, "filter": f, "seconds": t} for f, n, t in (
        ("ekf", "mpc", 90.0), ("ukf", "mpc", 30.0), ("ekf", "adp", 60.0), ("ukf", "adp", 50.0),
        ("ekf", "dp", 5.0), ("ukf", "dp", 5.0), ("ekf", "soc_lqr_dmd", 1.0),
        ("ekf", "soc_bilinear_sdre", 2.0), ("ukf", "soc_lqr_dmd", 1.0),
        ("ukf", "soc_bilinear_sdre", 1.0),
        *(("ekf", n, 0.5) for n in ("ce_lqr", "full_information", "cautious")))]
    with open(out / "summary.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["controller", "filter", "seconds"])
        writer.writeheader()
        writer.writerows(rows)
    with open(out / "training.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["model", "filter", "minutes", "epochs",
                                                "monitor", "val_multistep"])
        writer.writeheader()
        writer.writerow({"model": "deep", "filter": "ukf", "minutes": 2.0, "epochs": 3,
                         "monitor": "m", "val_multistep": 1.0})
    planned = benchmark.jobs(spec, problems, names, out)
    # the eKF's others lack dual_ah's time: untimed, first; the UKF's others: untimed too
    assert [label for label, _, _ in planned] == [
        "ekf others", "ukf others", "ukf method", "ekf mpc", "ekf adp", "ukf adp", "ukf mpc",
        "ekf dp", "ukf dp", "ekf method"]


@pytest.mark.slow  # four processes, two of them with two workers each
def test_the_filters_side_by_side_make_one_processs_rows_and_a_killed_one_resumes(tmp_path):
    """workers=2 runs the eKF's and the UKF's jobs in processes of their own: a worker killed
    makes the run fail naming it (no summary written), the same command resumes (the finished
    rows read in its own process, a rerun of a finished table starting no job), and the table
    is the one a single process makes."""
    both = "[ekf,ukf]"
    killed = _bench(tmp_path / "a", "workers=2", filters=both,
                    env={"DEEPKSOC_KILL_AT": "benchmark.ukf.full_information"})
    assert killed.returncode != 0
    assert "the job 'ukf others' ended without finishing (killed by SIGKILL)" in killed.stderr, \
        killed.stderr[-2000:]
    assert not (tmp_path / "a" / "ah" / "summary.csv").exists()
    assert {p.name for p in (tmp_path / "a" / "ah" / "ukf").glob("*.json")} == {
        "ce_lqr.json", "full_information.json"}
    # the eKF's job may have finished rows, or all of them, before it was stopped
    finished = {f: len(list((tmp_path / "a" / "ah" / f).glob("*.json"))) for f in ("ekf", "ukf")}
    resumed = _bench(tmp_path / "a", "workers=2", filters=both)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    log = resumed.stdout + resumed.stderr
    assert "side by side in up to 2 processes" in log
    # the finished rows are read in the command's process; the rest run in jobs
    assert log.count("reusing the evaluation") == sum(finished.values()) and "] reusing" not in log
    if finished["ekf"] < 4:
        assert "2 jobs, 2 processes at a time" in log and "[ukf others] benchmark" in log
    else:  # one job left: it runs in the command's process
        assert " jobs, " not in log
    again = _bench(tmp_path / "a", "workers=2", filters=both)  # everything finished: no job
    assert again.returncode == 0, again.stderr[-2000:]
    assert (again.stdout + again.stderr).count("reusing the evaluation") == 8
    assert " jobs, " not in again.stdout + again.stderr
    alone = _bench(tmp_path / "b", "workers=1", filters=both)
    assert alone.returncode == 0, alone.stderr[-2000:]
    assert "side by side" not in alone.stdout + alone.stderr
    timed = ("online_compute", "seconds")
    a, b = ([{k: v for k, v in r.items() if k not in timed}
             for r in _summary(tmp_path / x / "ah" / "summary.csv")] for x in "ab")
    assert a == b and [r["filter"] for r in a] == ["ekf"] * 4 + ["ukf"] * 4


@pytest.mark.slow  # CE data, two fits, five designs, a tuning
def test_the_methods_controllers_are_made_by_the_pipeline_and_evaluated_beside_ce(tmp_path):
    spec = _spec("astrom_helmersson_b05", "benchmark.controllers=[soc_lqr_dmd,soc_bilinear_sdre]",
                 "benchmark.n_seeds=10", "benchmark.filters=[ekf]", "benchmark.val_seeds=4",
                 "benchmark.weights=[1.0]")
    rows = benchmark.run(spec, tmp_path / "ah")
    assert [r["controller"] for r in rows] == ["ce_lqr", "full_information", "soc_lqr_dmd",
                                               "soc_bilinear_sdre"]
    assert all(r["n_seeds"] == 10 and np.isfinite(r["mean_realised"]) for r in rows)
    made = {p.name for p in (tmp_path / "ah" / "ekf").iterdir()}
    assert {"ce.npz", "dmd.pt", "bilinear_dmd.pt", "soc_bilinear_sdre.gain.pt"} <= made


def test_a_failed_design_is_a_row_that_says_why_and_outlives_a_later_subset_run(tmp_path):
    """A controller whose design failed is no controller: its row has no seeds and no numbers,
    its note gives the reason in summary.md and the figure, and a later run of other controllers
    keeps it (summary.csv round trip)."""
    spec = SimpleNamespace(name="p", description="a problem", timing="current", floor=None)
    evaluations = {("ekf", "ce_lqr"): _ev("ce_lqr", [3.0, 5.0]),
                   ("ekf", "full_information"): _ev("full_information", [1.0, 1.0])}
    reason = "UnstabilisableError: (A, B) is not stabilisable: the mode λ = 1.97"
    rows = benchmark.merged([], [*benchmark.summary_rows(evaluations),
                                 *benchmark.failed_rows({("ekf", "soc_lqr_edmd"): reason})],
                            ["ce_lqr", "full_information", "soc_lqr_edmd"])
    benchmark.write(spec, rows, tmp_path)
    failed = next(r for r in benchmark.read_rows(tmp_path / "summary.csv")
                  if r["controller"] == "soc_lqr_edmd")
    assert failed["n_seeds"] == 0 and failed["note"] == f"design failed: {reason}"
    assert all(math.isnan(failed[k]) for k in ("mean_realised", "diverged", "recovered"))
    text = (tmp_path / "summary.md").read_text()
    assert f"* soc_lqr_edmd (ekf): design failed: {reason}" in text and "nan" not in text
    again = benchmark.merged(benchmark.read_rows(tmp_path / "summary.csv"),
                             benchmark.summary_rows(evaluations), ["ce_lqr", "full_information"])
    assert [r["controller"] for r in again] == ["ce_lqr", "full_information", "soc_lqr_edmd"]


def test_the_deep_models_training_is_tabled_beside_the_summary_and_kept_across_runs(tmp_path):
    """Each deep model's epochs, best epoch, minutes and the monitored metric it reached: in
    training.csv and summary.md; a run that trained one model keeps the other's row."""
    spec = SimpleNamespace(name="p", description="a problem", timing="current", floor=None,
                           deep_callbacks="closed_loop_best", deep_epochs=70)
    metrics = {"epochs": 19, "best_epoch": 9, "train_seconds": 151.5, "val_multistep": 0.0894,
               "val_realised_cost": 18.2, "val_diverged": 0.0, "monitor": "val/realised_cost"}
    first = benchmark.training_rows({"ekf": {"deep": metrics, "deep_bilinear": metrics}})
    benchmark.write(spec, [], tmp_path, first)
    kept = benchmark.read_training(tmp_path / "training.csv")
    assert kept == first
    assert kept[0]["minutes"] == pytest.approx(151.5 / 60)
    text = (tmp_path / "summary.md").read_text()
    assert "| deep | ekf | 19 | 9 | 2.52 | val/realised_cost | 18.2 | 0.00 | 0.0894 |" in text
    assert "benchmark.deep_callbacks=closed_loop_best" in text
    retrained = benchmark.training_rows({"ekf": {"deep": {**metrics, "epochs": 12}}})
    both = benchmark.merged_training(kept, retrained)
    assert [(r["model"], r["epochs"]) for r in both] == [("deep", 12), ("deep_bilinear", 19)]


def test_the_figure_is_drawn_again_only_when_its_rows_change(tmp_path):
    """figure(): a second call with the same rows keeps the file (not drawn again); other rows,
    or a figure whose digest beside it is gone, are drawn afresh."""
    rows = {"p": [{"controller": "cautious", "filter": "ekf", "recovered": 0.5, "n_seeds": 10,
                   "diverged": 0.0}]}
    path = benchmark.figure(rows, tmp_path / "recovered.png")
    first = path.stat().st_mtime_ns
    os.utime(path, ns=(first - 10**9, first - 10**9))  # older than any redraw could be
    aged = path.stat().st_mtime_ns
    assert benchmark.figure(rows, path).stat().st_mtime_ns == aged
    other = {"p": [{**rows["p"][0], "recovered": 0.25}]}
    assert benchmark.figure(other, path).stat().st_mtime_ns > aged
    os.utime(path, ns=(first - 10**9, first - 10**9))
    (tmp_path / ".recovered.png.drawn").unlink()
    assert benchmark.figure(other, path).stat().st_mtime_ns > aged


def test_the_deep_models_validation_runs_the_problems_closed_loop():
    """A problem's deep model is judged during training on the problem's own closed loop (its
    horizon, initial state and divergence bound), unless the settings say otherwise."""
    from deepksoc.pipeline.problem import Problem

    pole = Problem.named("unknown_pole")
    cfg = pole.train_config("ce.npz", groups={"callbacks": "closed_loop_best"})
    loop = cfg.callbacks.closed_loop
    assert (loop.horizon, loop.x0, loop.divergence_bound) == (200, "prior", 1e6)
    assert cfg.callbacks.early_stopping.monitor == "val/realised_cost"
    assert pole.train_config("ce.npz", {"callbacks.closed_loop.horizon": 7}
                             ).callbacks.closed_loop.horizon == 7
    assert Problem.named("paper").train_config("ce.npz").callbacks.closed_loop.horizon == 1000
    # a problem's own training settings (benchmark.train, nested) reach the step's config
    from deepksoc import config

    spec = _spec("unknown_gain")
    settings = config.dotted(spec.train)
    assert settings == {"callbacks.closed_loop.n_seeds": 200}
    assert Problem.from_spec(spec).train_config("ce.npz", settings).callbacks.closed_loop.n_seeds == 200
    assert config.dotted({"a": {"b": 1, "c": {"d": [2]}}, "e": {}}) == {"a.b": 1, "a.c.d": [2],
                                                                        "e": {}}


@pytest.mark.slow  # tiny CE data, a deep model trained to its early stop
def test_the_deep_and_edmd_rows_are_made_the_deep_one_trained_to_its_stop(tmp_path):
    """readout_models on the paper's plant at tiny sizes: the deep model trained with the
    closed-loop callbacks stops on them and reports its epochs, best epoch and monitor; the eDMD
    fits the polynomial dictionary; only the named read-outs are designed."""
    from artefacts import DATA, TRAIN

    from deepksoc.pipeline import compare
    from deepksoc.pipeline.problem import Problem

    problem = Problem.of("paper", data="many")
    trained = {}
    made = compare.readout_models(
        problem, tmp_path, deep_epochs=30, search_epochs=0, kinds=["edmd", "deep"],
        names=["soc_lqr_edmd", "soc_lqr_deep"], deep_callbacks="closed_loop_best",
        trained=trained, simulate=DATA,
        train={**TRAIN, "callbacks.early_stopping.patience": 1})
    assert set(made) == {"soc_lqr_edmd", "soc_lqr_deep"}
    deep = trained["deep"]
    assert deep["monitor"] == "val/realised_cost"
    assert 1 <= deep["best_epoch"] <= deep["epochs"] < 30  # stopped by the callback, not the cap
    assert deep["epochs"] <= deep["best_epoch"] + 1  # patience 1
    assert math.isfinite(deep["val_realised_cost"]) and deep["train_seconds"] > 0
    from deepksoc import models
    edmd = models.load_model(made["soc_lqr_edmd"][0])
    assert edmd.observables == ["poly2"]
    # a rerun trains nothing: the cached training and its record, the same checkpoint
    again = {}
    compare.readout_models(
        problem, tmp_path, deep_epochs=30, search_epochs=0, kinds=["deep"],
        names=["soc_lqr_deep"], deep_callbacks="closed_loop_best", trained=again,
        simulate=DATA, train={**TRAIN, "callbacks.early_stopping.patience": 1})
    assert again["deep"] == deep


def test_the_documented_rerun_of_the_deep_and_edmd_rows_composes_on_every_problem():
    """docs/benchmarks.md "The deep and eDMD rows at their best": its controllers apply to every
    problem the method's rows apply to."""
    rows = ("[soc_lqr_dmd,soc_lqr_edmd,soc_lqr_deep,soc_bilinear_sdre,soc_edmd_bilinear_sdre,"
            "soc_deep_bilinear_sdre]")
    for name in ("paper", "cubic_sensor", "astrom_helmersson_b05", "unknown_pole",
                 "unknown_gain", "light_dark_terminal", "two_slope_sensor"):
        chosen = benchmark.chosen_controllers(_spec(name, f"benchmark.controllers={rows}"))
        assert chosen[2:] == rows.strip("[]").split(","), name


@pytest.mark.parametrize("name,candidates", [("light_dark_terminal", 11 ** 2), ("paper", 41)])
def test_the_lifted_lookahead_is_built_from_the_problems_lookahead_option(name, candidates):
    """light-dark's two inputs: conf/policy/lookahead_coarse.yaml's 11 candidates per input (a
    tensor grid of 41² = 1681 candidates × 81 branches each took 80 s a step for 1000 beliefs)."""
    from deepksoc.pipeline.problem import Problem
    spec = _spec(name)
    look = Problem.from_spec(spec).policy(spec.lookahead, "lookahead_lifted", {
        "value": {"_target_": "deepksoc.policies.lookahead.NoValue"}})
    assert look.grid.shape == (candidates, look.system.input_dim)


def test_a_sweep_over_problems_starts_the_slowest_first_by_their_recorded_times(tmp_path):
    """A problem's time is its rows' seconds and its deep models' training; one never timed
    (no table, or a table of an older deepksoc without seconds) starts first."""
    def table(name, seconds, training_minutes=()):
        rows = [{**dict.fromkeys(benchmark.COLUMNS, 1), "controller": f"c{i}", "filter": "ekf",
                 "settings": "", "note": "", "seconds": s} for i, s in enumerate(seconds)]
        folder = tmp_path / name
        folder.mkdir()
        with open(folder / "summary.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=benchmark.COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
        if training_minutes:
            with open(folder / "training.csv", "w", newline="") as fh:
                writer = csv.DictWriter(fh, fieldnames=benchmark.TRAINING_COLUMNS)
                writer.writeheader()
                writer.writerows({**dict.fromkeys(benchmark.TRAINING_COLUMNS, 0), "model": "deep",
                                  "filter": "ekf", "monitor": "m", "minutes": m}
                                 for m in training_minutes)

    table("quick", [10.0, 20.0], [1.0])
    table("slow", [500.0])
    table("untimed", [float("nan")])
    assert benchmark.recorded_seconds(tmp_path / "quick") == pytest.approx(90.0)
    assert benchmark.slowest_first(["quick", "slow", "untimed", "new"], tmp_path) == [
        ("untimed", None), ("new", None), ("slow", 500.0), ("quick", pytest.approx(90.0))]
    argv, said = benchmark.sweep_slowest_first(
        ["-m", "hydra/launcher=local_parallel", "benchmark=quick,slow,new"], tmp_path)
    assert argv == ["-m", "hydra/launcher=local_parallel", "benchmark=new,slow,quick"]
    assert said.endswith("new (not timed), slow (8 min), quick (2 min)")
    for unchanged in (["benchmark=quick,slow"], ["-m", "benchmark=quick"],
                      ["-m", "benchmark=quick,slow", "out_dir=here"],
                      ["-m", "benchmark=glob(quick*)"]):
        assert benchmark.sweep_slowest_first(unchanged, tmp_path) == (unchanged, "")


@pytest.mark.slow  # CE data, a fit, a design, two tunings, four lookaheads
def test_the_lifted_lookahead_reads_its_designs_value_at_the_rows_tuned_weight(tmp_path):
    """lookahead_lifted on soc_lqr_dmd's value takes the w that row is tuned to (here the grid's
    one, 100), not its gain file's (1), and its ``benchmark.tuned`` setting (here the nodes'
    one value, 1: the branch at the predicted measurement): its seeds realise what a lookahead
    built so by hand does, and not what one at the file's w or at the option's own nodes (9,
    the expectation) does."""
    from deepksoc.pipeline.problem import Problem

    spec = _spec("cubic_sensor", "benchmark.controllers=[lookahead_lifted]",
                 "benchmark.n_seeds=6", "benchmark.filters=[ekf]", "benchmark.val_seeds=3",
                 "benchmark.weights=[100.0]", "benchmark.tuned.lookahead_lifted.nodes=[1]")
    benchmark.run(spec, tmp_path / "cubic")
    ran = evaluation.load_evaluation(tmp_path / "cubic" / "ekf" / "lookahead_lifted.json")
    problem = Problem.from_spec(spec)
    value = {"_target_": "deepksoc.policies.lookahead.LiftedValue",
             "model": str(tmp_path / "cubic" / "ekf" / "dmd.pt"),
             "gain": str(tmp_path / "cubic" / "ekf" / "soc_lqr_dmd.gain.pt")}
    at_w = {**value, "uncertainty_weight": 100.0}
    by_hand = problem.evaluate({
        "at_w": problem.policy(spec.lookahead, "at_w", {"value": at_w, "nodes": 1}),
        "at_file": problem.policy(spec.lookahead, "at_file", {"value": value, "nodes": 1}),
        "at_9": problem.policy(spec.lookahead, "at_9", {"value": at_w})}, n_seeds=6)
    realised = ran.column("lookahead_lifted", "realised_cost")
    np.testing.assert_allclose(realised, by_hand.column("at_w", "realised_cost"), rtol=1e-9)
    for other in ("at_file", "at_9"):
        assert not np.allclose(realised, by_hand.column(other, "realised_cost"), rtol=1e-6)
