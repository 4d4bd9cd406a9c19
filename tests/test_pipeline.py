"""The pipeline's steps (deepksoc.pipeline), end to end at tiny sizes, in this process: each
step's output, what it records, what it refuses, and the reuse of an output the same config
made before (a killed run picks up where it stopped: tests/test_interruptions.py)."""

import csv
import json
import os
import shutil

import pytest
import torch
from artefacts import TINY_DATA, TINY_EVAL, TINY_TRAIN

from deepksoc import data, evaluation, filters, models, policies, systems
from deepksoc.cli import demo
from deepksoc.errors import ConfigError, DatasetError, ModelFileError, SystemMismatchError
from deepksoc.pipeline import compose, steps, training

OTHER = ("system=paper", "system.process_var=0.1")  # the paper's plant with another Σw


def _same(rows, other) -> bool:
    """Rows equal, NaN (a metric a run has none of) equal to NaN."""
    return json.dumps(rows) == json.dumps(other)


def _dataset(tmp_path, name="d.npz", *overrides):
    return steps.simulate(compose("simulate", [*TINY_DATA, f"out={tmp_path / name}", *overrides]))


@pytest.fixture
def model_path(tmp_path, artefacts):
    """The session's dataset and DMD model (with its gain), copied into this test's folder."""
    shutil.copy(artefacts.dataset, tmp_path / "d.npz")
    path, _ = steps.fit(compose("fit", [f"data_path={tmp_path / 'd.npz'}"]))
    assert path == tmp_path / "models" / "dmd-d.pt"
    steps.design_gain(compose("design", [f"model_path={path}"]))
    return path


# -- simulate ------------------------------------------------------------------------------

@pytest.mark.parametrize("data_group", ["paper", "many"])
def test_simulate_writes_a_loadable_dataset_that_records_its_recipe(tmp_path, data_group):
    path, ds = steps.simulate(compose("simulate", [f"data={data_group}", "data.n_traj=3",
                                                   "data.horizon=7", f"out={tmp_path / 'd.npz'}"]))
    assert path == tmp_path / "d.npz"
    assert ds.eta.shape == (3, 8, 9) and ds.u.shape == (3, 7, 1)
    assert ds.meta["system"]["name"] == "paper" and ds.meta["filter"] == {"name": "ekf"}
    assert ds.meta["data"]["n_traj"] == 3 and ds.meta["seed"] == 0


def test_same_seed_same_dataset_bit_for_bit_and_a_linear_plant(tmp_path):
    (a, _), (b, _) = _dataset(tmp_path, "a.npz"), _dataset(tmp_path, "b.npz")
    c, _ = _dataset(tmp_path, "c.npz", "data.seed=1")
    da, db, dc = data.load(a), data.load(b), data.load(c)
    assert torch.equal(da.eta, db.eta) and torch.equal(da.u, db.u)
    assert not torch.equal(da.eta, dc.eta)
    _, lin = _dataset(tmp_path, "l.npz", "system=linear")
    assert lin.eta.shape == (20, 13, 5)


def test_a_dataset_made_by_the_same_config_is_reused_and_another_is_rewritten(tmp_path):
    path, _ = _dataset(tmp_path)
    stamp = path.stat().st_mtime_ns
    again, ds = _dataset(tmp_path)
    assert again == path and path.stat().st_mtime_ns == stamp
    _dataset(tmp_path, "d.npz", "data.seed=4")
    assert path.stat().st_mtime_ns != stamp and data.load(path).meta["seed"] == 4
    _dataset(tmp_path, "d.npz", "filter=ukf")  # another filter: another dataset
    assert data.load(path).meta["filter"]["name"] == "ukf"


def test_bad_values_are_refused_with_the_key_and_nothing_is_written(tmp_path):
    for override, needle in (("data.n_traj=0", "data.n_traj"), ("data.seed=-3", "data.seed"),
                             ("data.input.std=-1", "std")):
        with pytest.raises(ConfigError, match=needle):
            _dataset(tmp_path, "x.npz", override)
    assert not (tmp_path / "x.npz").exists()


# -- fit, design, evaluate -----------------------------------------------------------------

@pytest.mark.parametrize("cost", ["paper", "reference"])
def test_fit_design_evaluate(tmp_path, model_path, cost):
    gain_path, result = steps.design_gain(compose("design", [f"model_path={model_path}",
                                                             f"cost={cost}", "overwrite=true"]))
    assert gain_path.name == "dmd-d.gain.pt" and result.report["riccati_residual"] < 1e-8
    loaded = policies.load(model_path)
    assert loaded.cost.weighting.value == cost
    assert repr(loaded) == (f"SOCLQR(soc_lqr, model=dmd, lifted_dim=10, w=1.0, filter=eKF, "
                            f"system=paper, source={model_path})")
    ce = policies.CELQR(torch.tensor([[1.0, 2.0, 3.0]]), loaded.cost)
    assert repr(ce) == "CELQR(ce_lqr, K=[[1.0, 2.0, 3.0]])"
    cfg = compose("evaluate", [f"eval.model={model_path}", *TINY_EVAL,
                               "eval.policies=[ce_lqr,full_information,zero]"])
    ev, paths = steps.evaluate(cfg, tmp_path / "eval")
    assert ev.policies == ["ce_lqr", "full_information", "zero", "soc_lqr"]
    with open(paths["results"]) as fh:
        assert tuple(next(csv.reader(fh))) == evaluation.COLUMNS


def test_design_with_uncertainty_weight_and_discount(model_path):
    with pytest.raises(ConfigError, match=r"holds a gain designed for .*overwrite=true"):
        steps.design_gain(compose("design", [f"model_path={model_path}",
                                             "cost.uncertainty_weight=3.0"]))
    _, r1 = steps.design_gain(compose("design", [f"model_path={model_path}",
                                                 "cost.uncertainty_weight=3.0", "overwrite=true"]))
    _, r2 = steps.design_gain(compose("design", [f"model_path={model_path}",
                                                 "design.discount=0.99", "overwrite=true"]))
    assert r1.report["uncertainty_weight"] == 3.0 and "discounted" in r2.report["method"]
    loaded = policies.load(model_path)  # the last design wins
    assert loaded.discount == 0.99 and loaded.cost.uncertainty_weight == 1.0
    again, r3 = steps.design_gain(compose("design", [f"model_path={model_path}",
                                                     "design.discount=0.99"]))
    torch.testing.assert_close(r3.K, r2.K)  # the same design: read back, not redone
    assert r3.report == models.load_gain(again)["report"]


def test_evaluate_refuses_unknown_policies_and_models_of_another_system(tmp_path, model_path):
    with pytest.raises(ConfigError, match="unknown policy 'greedy'.*configured: ce_lqr"):
        steps.evaluate(compose("evaluate", ["eval.policies=[ce_lqr,greedy]", *TINY_EVAL]),
                       tmp_path / "a")
    with pytest.raises(ConfigError, match="state dimension 3.*'linear' has 2"):
        steps.evaluate(compose("evaluate", ["system=linear", f"eval.model={model_path}",
                                            *TINY_EVAL]), tmp_path / "b")
    with pytest.raises(ModelFileError, match=r"a dataset, not a model.*python -m deepksoc.fit"):
        steps.evaluate(compose("evaluate", [f"eval.model={tmp_path / 'd.npz'}", *TINY_EVAL]),
                       tmp_path / "c")
    with pytest.raises(DatasetError, match="no such dataset"):
        steps.fit(compose("fit", [f"data_path={tmp_path / 'none.npz'}"]))


@pytest.mark.slow  # four evaluations
def test_evaluate_can_redesign_for_another_uncertainty_weight(tmp_path, model_path):
    base = ["eval.policies=[]", f"+eval.models.m={model_path}", *TINY_EVAL]

    def realised(*more):
        ev, _ = steps.evaluate(compose("evaluate", [*base, *more]), tmp_path / "e", replace=True)
        return [r["realised_cost"] for r in ev.rows]

    stored = realised()
    assert realised("eval.redesign=true") == stored  # w = 1: the stored design
    assert realised("eval.redesign=true", "cost.uncertainty_weight=3.0") != stored
    assert realised("cost.uncertainty_weight=3.0") == stored  # the gain file's, unless redesigned


def test_an_evaluation_folder_is_reused_for_its_config_and_refused_for_another(tmp_path, model_path):
    cfg = compose("evaluate", [f"eval.model={model_path}", *TINY_EVAL])
    ev, paths = steps.evaluate(cfg, tmp_path / "e")
    stamp = paths["results"].stat().st_mtime_ns
    again, _ = steps.evaluate(cfg, tmp_path / "e")
    assert _same(again.rows, ev.rows) and paths["results"].stat().st_mtime_ns == stamp
    other = compose("evaluate", [f"eval.model={model_path}", *TINY_EVAL, "eval.seed=5"])
    with pytest.raises(ConfigError, match="holds a finished evaluate run of another configuration"):
        steps.evaluate(other, tmp_path / "e")
    redone, _ = steps.evaluate(other, tmp_path / "e", replace=True)
    assert {r["seed"] for r in redone.rows} == {5, 6}
    # a model refitted at the same path is another evaluation
    refit = models.load_model(model_path)
    models.save_model(refit, model_path, {**refit.meta, "refit": True})
    steps.design_gain(compose("design", [f"model_path={model_path}"]))
    with pytest.raises(ConfigError, match="another configuration"):
        steps.evaluate(cfg, tmp_path / "e")


def test_an_evaluation_of_the_same_model_files_moved_elsewhere_is_reused_and_an_older_marker_too(
        tmp_path, model_path):
    """The model is keyed by its content: a copy at another path (a moved results folder) is the
    same evaluation; a marker keyed by the path as well (deepksoc before 2026-12-24) is read as
    this key's where the path is the same."""
    from deepksoc.pipeline import cache

    moved = tmp_path / "elsewhere" / model_path.name
    moved.parent.mkdir()
    for p in (model_path, models.gain_path_for(model_path)):
        shutil.copy2(p, moved.parent / p.name)
    cfg = compose("evaluate", [f"eval.model={model_path}", *TINY_EVAL])
    ev, paths = steps.evaluate(cfg, tmp_path / "e")
    stamp = paths["results"].stat().st_mtime_ns
    again, _ = steps.evaluate(compose("evaluate", [f"eval.model={moved}", *TINY_EVAL]),
                              tmp_path / "e")
    assert _same(again.rows, ev.rows) and paths["results"].stat().st_mtime_ns == stamp
    # the older marker: the same record under the key that held eval.model's path
    marker = tmp_path / "e" / cache.MARKER
    record = json.loads(marker.read_text())
    unused = tuple(f"policy.{n}" for n in cfg.policy if n not in cfg.eval.policies)
    old = cache.key("evaluate", cfg, ignore=steps.EVALUATE_IGNORES + unused,
                    inputs=steps._files({"soc_lqr": cfg.eval.model}))
    assert old != record["key"]
    marker.write_text(json.dumps({**record, "key": old}))
    kept, _ = steps.evaluate(cfg, tmp_path / "e")
    assert _same(kept.rows, ev.rows) and paths["results"].stat().st_mtime_ns == stamp
    assert json.loads(marker.read_text())["key"] == record["key"]


def test_fit_names_models_by_their_settings_reuses_a_fit_and_never_overwrites_another(tmp_path,
                                                                                     model_path):
    data_path = tmp_path / "d.npz"
    elu, _ = steps.fit(compose("fit", [f"data_path={data_path}", "model.observables=[elu]",
                                       "model.ridge=1e-6"]))
    assert elu.name == "dmd+elu-ridge1e-06-d.pt" and model_path.name == "dmd-d.pt"
    assert models.load_model(model_path).lifted_dim == 10 and models.load_model(elu).lifted_dim == 19
    stamp = model_path.stat().st_mtime_ns
    again, _ = steps.fit(compose("fit", [f"data_path={data_path}"]))  # the same settings: reused
    assert again == model_path and model_path.stat().st_mtime_ns == stamp
    with pytest.raises(ConfigError, match="overwrite=true"):
        steps.fit(compose("fit", [f"data_path={data_path}", "model.ridge=1e-3",
                                  f"out={model_path}"]))
    assert models.load_model(model_path).lifted_dim == 10
    steps.fit(compose("fit", [f"data_path={data_path}", "model.observables=[elu]",
                              "model.ridge=1e-6", f"out={model_path}", "overwrite=true"]))
    assert models.load_model(model_path).lifted_dim == 19


@pytest.mark.slow  # four steps, each twice
def test_every_consumer_refuses_a_file_of_another_system(tmp_path, model_path):
    """A dataset / model of the paper's plant, read with another Σw configured: fit, design,
    evaluate, train and policies.load refuse it naming both systems and the differing field;
    allow_system_mismatch=true goes on with a warning."""
    data_path = tmp_path / "d.npz"
    calls = {
        "fit": lambda *o: steps.fit(compose("fit", [f"data_path={data_path}",
                                                    f"out={tmp_path / 'm2.pt'}", *OTHER, *o])),
        "design": lambda *o: steps.design_gain(compose("design", [
            f"model_path={model_path}", *OTHER, f"out={tmp_path / 'g2.pt'}", *o])),
        "evaluate": lambda *o: steps.evaluate(compose("evaluate", [
            f"eval.model={model_path}", *TINY_EVAL, "eval.policies=[]", *OTHER, *o]),
            tmp_path / "ev", replace=True),
        "train": lambda *o: training.train(compose("train", [
            f"train.data_path={data_path}", "trainer=debug", *TINY_TRAIN, *OTHER, *o]),
            tmp_path / "tr", replace=True),
    }
    for name, call in calls.items():
        with pytest.raises(SystemMismatchError, match=r"(?s)made for system 'paper'.*process_cov") as info:
            call()
        assert info.value.fields == ["arguments.process_var", "process_cov"], name
        with pytest.warns(UserWarning, match="(?s)process_cov.*going on"):
            call("allow_system_mismatch=true")
    with pytest.raises(SystemMismatchError, match="process_cov"):
        policies.load(model_path, system=systems.build("paper", process_var=0.1))
    policies.load(model_path, system=systems.build("paper"))  # its own system: accepted


# -- train ---------------------------------------------------------------------------------

@pytest.mark.slow  # three trainings
def test_a_finished_training_run_is_reused_and_a_run_of_another_config_refused(tmp_path,
                                                                              artefacts):
    cfg = compose("train", [f"train.data_path={artefacts.dataset}", *TINY_TRAIN,
                            "trainer.max_epochs=1"])
    first = training.train(cfg, tmp_path)
    stamp = first["best"].stat().st_mtime_ns
    again = training.train(cfg, tmp_path)
    assert again["best"] == first["best"] and first["best"].stat().st_mtime_ns == stamp
    assert again["metrics"] == first["metrics"]
    other = compose("train", [f"train.data_path={artefacts.dataset}", *TINY_TRAIN,
                              "trainer.max_epochs=2"])
    with pytest.raises(ConfigError, match="holds a finished train run of another configuration"):
        training.train(other, tmp_path)
    with pytest.raises(ConfigError, match="overwrite=true"):
        training.train(other, tmp_path)
    overwritten = compose("train", [f"train.data_path={artefacts.dataset}", *TINY_TRAIN,
                                    "trainer.max_epochs=2", "overwrite=true"])
    assert training.train(overwritten, tmp_path)["metrics"]["epochs"] == 2
    # the folder holds one run: no best-v1.ckpt beside a stale best.ckpt, one event file
    assert sorted(p.name for p in (tmp_path / "checkpoints").glob("*.ckpt")) == ["best.ckpt", "last.ckpt"]
    assert len(list((tmp_path / "tb").glob("events.out.tfevents.*"))) == 1
    assert training.train(other, tmp_path, replace=True)["metrics"]["epochs"] == 2


@pytest.mark.slow  # a training
def test_a_training_folder_copied_with_its_dataset_is_reused_where_it_now_lies(tmp_path,
                                                                              artefacts):
    """The dataset is keyed by its content, the run's files are recorded relative to its
    folder: a benchmark's folder copied elsewhere trains nothing again, and names its copy's
    checkpoint, not the original's."""
    (tmp_path / "a").mkdir()
    shutil.copy(artefacts.dataset, tmp_path / "a" / "ce.npz")

    def train(where):
        return training.train(compose("train", [f"train.data_path={tmp_path / where / 'ce.npz'}",
                                                *TINY_TRAIN, "trainer.max_epochs=1"]),
                              tmp_path / where / "deep")
    first = train("a")
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    shutil.rmtree(tmp_path / "a")
    again = train("b")
    assert again["best"] == tmp_path / "b" / "deep" / "checkpoints" / "best.ckpt"
    assert again["best"].is_file() and again["metrics"] == first["metrics"]


# -- the demo ------------------------------------------------------------------------------

@pytest.mark.slow
def test_demo_runs_end_to_end_at_tiny_size_and_a_rerun_reuses_every_step(tmp_path, capsys):
    # the demo's data=paper trajectory, 600 steps instead of 10,000 (a setting of its simulate step)
    args = [f"demo.data_dir={tmp_path / 'data'}", f"demo.out_dir={tmp_path / 'out'}",
            "demo.n_seeds=2", "demo.horizon=20", "demo.deep_epochs=1",
            "demo.simulate={data: {horizon: 600}}"]
    out = demo.run(compose("demo", args))
    text = capsys.readouterr().out
    for filt in ("eKF", "UKF"):
        for policy in ("ce_lqr", "soc_lqr_dmd", "soc_lqr_deep", "full_information"):
            assert f"| {policy} ({filt}) |" in text
    # the heading names the interval the brackets are: the median's order-statistic one
    assert f"2 seeds x 20 steps, {evaluation.MEDIAN_INTERVAL}" in text
    ev = out["evaluations"]["ekf"]
    med, lo, hi = (f"{v:.3g}" for v in evaluation.median_interval(ev.column("ce_lqr", "realised_cost")))
    assert f"| ce_lqr (eKF) | {med} [{lo}, {hi}] |" in text
    for filt in ("ekf", "ukf"):
        assert out["paths"][filt]["results"].is_file()
        listed = json.loads(out["paths"][filt]["models"].read_text())
        assert set(listed) == {"soc_lqr_dmd", "soc_lqr_deep"} and all(map(os.path.isfile, listed.values()))
        assert {r["filter"] for r in out["evaluations"][filt].rows} == {filt}
    # each filter's models were made from the CE data of that filter
    ukf_models = list((tmp_path / "data" / "models").glob("*_ukf.pt"))
    assert len(ukf_models) == 1
    assert models.recorded_filter(models.load_model(ukf_models[0])) == filters.build("ukf")
    made = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*")
            if p.suffix in (".npz", ".pt", ".ckpt", ".csv")}
    again = demo.run(compose("demo", args))
    assert {p: p.stat().st_mtime_ns for p in made} == made  # nothing made twice
    assert capsys.readouterr().out.split("== the table")[1] == text.split("== the table")[1]
    assert _same(again["evaluations"]["ekf"].rows, out["evaluations"]["ekf"].rows)


def test_demo_refuses_unknown_options():
    with pytest.raises(ConfigError, match="n_seed"):
        compose("demo", ["demo.n_seed=2"])
    with pytest.raises(ConfigError, match="demo.n_seeds"):
        compose("demo", ["demo.n_seeds=many"])
    with pytest.raises(ConfigError, match="demo.cost: no cost 'papr'"):
        demo.run(compose("demo", ["demo.cost=papr"]))
    with pytest.raises(ConfigError, match="demo.filters"):
        demo.run(compose("demo", ["demo.filters=[]"]))


def test_a_finished_training_and_search_are_reused_without_the_trainer(artefacts, monkeypatch,
                                                                       tmp_path):
    """Problem.train and Problem.search find a run finished in their folder with their own key
    by its marker alone: a benchmark rerun whose trainings are done never imports the trainer
    (Lightning, 3–4 s). The training module is blocked here: a reuse passes, and a run of
    another setting — for the training step to decide — reaches the blocked import."""
    import sys

    from artefacts import SEARCH, TRAIN

    import deepksoc.pipeline as pipeline

    problem = artefacts.problem()
    made = artefacts.deep
    best = problem.search("affine", tmp_path / "search", SEARCH)
    monkeypatch.delattr(pipeline, "training")
    monkeypatch.setitem(sys.modules, "deepksoc.pipeline.training", None)
    again = problem.train(artefacts.dataset, artefacts.path("deep"),
                          {**TRAIN, "trainer.max_epochs": 1}, replace=False)
    assert again.keys() == made.keys() and again["best"] == made["best"]
    assert again["gain"] == made["gain"] and again["best"].is_file()
    assert problem.search("affine", tmp_path / "search", SEARCH) == best
    with pytest.raises(ImportError):
        problem.train(artefacts.dataset, artefacts.path("deep"),
                      {**TRAIN, "trainer.max_epochs": 2}, replace=False)
    with pytest.raises(ImportError):
        problem.search("affine", tmp_path / "search", {**SEARCH, "search.n_seeds": 9})
