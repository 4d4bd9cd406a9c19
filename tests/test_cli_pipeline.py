import csv
import json
import os
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir

from deepksoc import evaluate, policies
from deepksoc.cli import demo
from deepksoc.cli import design as design_cli
from deepksoc.cli import evaluate as evaluate_cli
from deepksoc.cli import fit as fit_cli
from deepksoc.cli import simulate as simulate_cli
from deepksoc.config import config_dir
from deepksoc.errors import ConfigError, DatasetError


def _compose(name, *overrides):
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


@pytest.fixture
def model_path(tmp_path):
    data_path, _ = simulate_cli.generate(_compose(
        "simulate", "data=many", "data.n_traj=30", "data.horizon=40", f"out={tmp_path / 'd.npz'}"))
    path, _ = fit_cli.fit(_compose("fit", f"data_path={data_path}"))
    assert path == tmp_path / "models" / "dmd-d.pt"
    return path


@pytest.mark.parametrize("weighting", ["paper", "reference"])
def test_fit_design_evaluate(tmp_path, model_path, weighting):
    gain_path, result = design_cli.design(_compose(
        "design", f"model_path={model_path}", f"design={weighting}"))
    assert gain_path.name == "dmd-d.gain.pt"
    assert result.report["riccati_residual"] < 1e-8
    cfg = _compose("evaluate", f"eval.model={model_path}", "eval.n_seeds=3", "eval.horizon=25",
                   "eval.policies=[ce_lqr,full_information,zero]", "eval.progress=false")
    ev, paths = evaluate_cli.run(cfg, out_dir=tmp_path / "eval")
    assert ev.policies == ["ce_lqr", "full_information", "zero", "soc_lqr"]
    with open(paths["results"]) as fh:
        header = next(csv.reader(fh))
    assert tuple(header) == evaluate.COLUMNS


def test_design_with_uncertainty_weight_and_discount(model_path):
    _, r1 = design_cli.design(_compose("design", f"model_path={model_path}",
                                       "design.uncertainty_weight=3.0"))
    _, r2 = design_cli.design(_compose("design", f"model_path={model_path}",
                                       "design.discount=0.99"))
    assert r1.report["uncertainty_weight"] == 3.0
    assert "discounted" in r2.report["method"]
    assert policies.load(model_path).design["discount"] == 0.99  # the last design wins


def test_evaluate_refuses_unknown_policy(model_path):
    cfg = _compose("evaluate", "eval.policies=[ce_lqr,greedy]", "eval.n_seeds=1", "eval.horizon=2")
    with pytest.raises(ConfigError, match="unknown policy 'greedy'"):
        evaluate_cli.run(cfg, out_dir="/tmp/unused")


def test_evaluate_refuses_a_model_of_another_system(model_path):
    cfg = _compose("evaluate", "system=linear", f"eval.model={model_path}", "eval.n_seeds=1",
                   "eval.horizon=2")
    design_cli.design(_compose("design", f"model_path={model_path}"))
    with pytest.raises(ConfigError, match="state dimension 3.*'linear' has 2"):
        evaluate_cli.run(cfg, out_dir="/tmp/unused")


def test_fit_refuses_a_missing_dataset(tmp_path):
    with pytest.raises(DatasetError, match="no such dataset"):
        fit_cli.fit(_compose("fit", f"data_path={tmp_path / 'none.npz'}"))


@pytest.mark.slow
@pytest.mark.parametrize("module,override,needle", [
    ("deepksoc.fit", "model.ridg=1", "ridg"),
    ("deepksoc.design", "design.uncertainty_weight=abc", "design.uncertainty_weight"),
    ("deepksoc.evaluate", "eval.n_seed=3", "n_seed"),
    ("deepksoc.design", "design=nosuch", "design/nosuch"),
])
def test_cli_refuses_mistyped_keys(tmp_path, module, override, needle):
    proc = subprocess.run([sys.executable, "-m", module, override, "model_path=x", "data_path=x",
                           f"hydra.run.dir={tmp_path}"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode != 0 and needle in proc.stderr + proc.stdout


@pytest.mark.slow
def test_cli_fit_requires_the_dataset_path(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "deepksoc.fit", f"hydra.run.dir={tmp_path}"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "data_path" in proc.stderr + proc.stdout


@pytest.mark.slow
def test_demo_runs_end_to_end_at_tiny_size(tmp_path, capsys):
    out = demo.run(_compose("demo", f"demo.data_dir={tmp_path / 'data'}",
                            f"demo.out_dir={tmp_path / 'out'}", "demo.n_seeds=2", "demo.horizon=20",
                            "demo.deep_epochs=1"))
    text = capsys.readouterr().out
    for filt in ("eKF", "UKF"):
        for policy in ("ce_lqr", "soc_lqr_dmd", "soc_lqr_deep", "full_information"):
            assert f"| {policy} ({filt}) |" in text
    for filt in ("ekf", "ukf"):
        assert out["paths"][filt]["results"].is_file()
        listed = json.loads(out["paths"][filt]["models"].read_text())
        assert set(listed) == {"soc_lqr_dmd", "soc_lqr_deep"} and all(map(os.path.isfile, listed.values()))
        assert {r["filter"] for r in out["evaluations"][filt].rows} == {filt}
    # each filter's models were made from the CE data of that filter
    from deepksoc import filters, models

    ukf_models = list((tmp_path / "data" / "models").glob("*_ukf.pt"))
    assert len(ukf_models) == 1
    assert models.recorded_filter(models.load_model(ukf_models[0])) == filters.resolve("ukf")


def test_demo_refuses_unknown_options():
    from deepksoc.config import compose

    with pytest.raises(ConfigError, match="n_seed"):
        compose("demo", ["demo.n_seed=2"])
    with pytest.raises(ConfigError, match="demo.n_seeds"):
        compose("demo", ["demo.n_seeds=many"])
    with pytest.raises(ConfigError, match="demo.weighting"):
        compose("demo", ["demo.weighting=papr"])
    with pytest.raises(ConfigError, match="demo.filters"):
        demo.run(compose("demo", ["demo.filters=[]"]))


def test_evaluate_can_redesign_with_another_uncertainty_weight(tmp_path, model_path):
    design_cli.design(_compose("design", f"model_path={model_path}"))
    base = ["eval.policies=[]", f"+eval.models.m={model_path}", "eval.n_seeds=2", "eval.horizon=20",
            "eval.progress=false"]
    ev1, _ = evaluate_cli.run(_compose("evaluate", *base), out_dir=tmp_path / "a")
    ev2, _ = evaluate_cli.run(_compose("evaluate", *base, "eval.uncertainty_weight=1.0"),
                              out_dir=tmp_path / "b")
    ev3, _ = evaluate_cli.run(_compose("evaluate", *base, "eval.uncertainty_weight=3.0"),
                              out_dir=tmp_path / "c")
    def realised(ev):
        return [r["realised_cost"] for r in ev.rows]

    assert realised(ev1) == realised(ev2)  # w = 1 is the stored design
    assert realised(ev1) != realised(ev3)


OTHER = "system.process_var=0.1"  # the paper's plant with another Σw: same dimensions


@pytest.mark.slow  # four entry points, each twice
def test_every_consumer_refuses_a_file_of_another_system(tmp_path, model_path):
    """A dataset / model of the paper's plant, read with another Σw configured: fit, design,
    evaluate, train and policies.load refuse it naming both systems and the differing field;
    allow_system_mismatch=true goes on with a warning."""
    from deepksoc import systems
    from deepksoc.cli import train as train_cli
    from deepksoc.errors import SystemMismatchError

    data = tmp_path / "d.npz"
    design_cli.design(_compose("design", f"model_path={model_path}"))
    calls = {
        "fit": lambda *o: fit_cli.fit(_compose("fit", f"data_path={data}", OTHER,
                                               f"out={tmp_path / 'm2.pt'}", *o)),
        "design": lambda *o: design_cli.design(_compose("design", f"model_path={model_path}", OTHER,
                                                        f"out={tmp_path / 'g2.pt'}", *o)),
        "evaluate": lambda *o: evaluate_cli.run(_compose(
            "evaluate", f"eval.model={model_path}", "eval.n_seeds=1", "eval.horizon=3",
            "eval.policies=[]", "eval.progress=false", OTHER, *o), out_dir=tmp_path / "ev"),
        "train": lambda *o: train_cli.train(_compose(
            "train", f"train.data_path={data}", "trainer=debug", "model.horizon=3",
            "model.latent_dim=2", "model.width=4", OTHER, *o), run_dir=tmp_path / "tr"),
    }
    for name, call in calls.items():
        with pytest.raises(SystemMismatchError, match=r"made for system 'paper'.*process_cov") as info:
            call()
        assert info.value.fields == ["process_cov"], name
        with pytest.warns(UserWarning, match="process_cov.*going on"):
            call("allow_system_mismatch=true")
    other = systems.make("paper", process_var=0.1)
    with pytest.raises(SystemMismatchError, match="process_cov"):
        policies.load(model_path, system=other)
    policies.load(model_path, system=systems.make("paper"))  # its own system: accepted


def test_a_dataset_given_as_a_model_is_named_as_such(tmp_path, model_path):
    from deepksoc.errors import ModelFileError

    data = tmp_path / "d.npz"
    with pytest.raises(ModelFileError, match=r"a dataset, not a model.*python -m deepksoc.fit"):
        evaluate_cli.run(_compose("evaluate", f"eval.model={data}", "eval.n_seeds=1",
                                  "eval.horizon=2"), out_dir=tmp_path / "ev")


def test_fit_names_models_by_their_settings_and_never_overwrites_another_silently(tmp_path, model_path):
    data = tmp_path / "d.npz"
    elu, _ = fit_cli.fit(_compose("fit", f"data_path={data}", "model.observables=[elu]",
                                  "model.ridge=1e-6"))
    assert elu.name == "dmd+elu-ridge1e-06-d.pt" and model_path.name == "dmd-d.pt"
    assert models_of(model_path).lifted_dim == 10 and models_of(elu).lifted_dim == 19
    again, _ = fit_cli.fit(_compose("fit", f"data_path={data}"))  # the same settings: fine
    assert again == model_path
    with pytest.raises(ConfigError, match="overwrite=true"):
        fit_cli.fit(_compose("fit", f"data_path={data}", "model.ridge=1e-3", f"out={model_path}"))
    assert models_of(model_path).lifted_dim == 10
    fit_cli.fit(_compose("fit", f"data_path={data}", "model.observables=[elu]", "model.ridge=1e-6",
                         f"out={model_path}", "overwrite=true"))
    assert models_of(model_path).lifted_dim == 19


def models_of(path):
    from deepksoc import models

    return models.load_model(path)
