import shutil

import pytest
import torch

from deepksoc import config, filters, models, systems
from deepksoc.errors import ConfigError, CovarianceError, SystemMismatchError, UnknownNameError
from deepksoc.pipeline import compose, steps
from deepksoc.systems import recorded
from deepksoc.systems.base import _batched_jacobian

EKF = filters.build("ekf")


def test_paper_system_matches_section_iv(paper):
    assert (paper.state_dim, paper.input_dim, paper.output_dim) == (3, 1, 1)
    torch.testing.assert_close(paper.process_cov, 0.2 * torch.eye(3, dtype=torch.float64))
    torch.testing.assert_close(paper.measurement_cov, torch.tensor([[0.2]], dtype=torch.float64))
    x = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    u = torch.tensor([[0.5], [1.0]], dtype=torch.float64)
    torch.testing.assert_close(paper.f(x, u), x @ paper.A.T + u @ paper.B.T)
    # ELU(6 - 3) = 3 and ELU(-3) = e^-3 - 1
    torch.testing.assert_close(paper.h(x, u)[:, 0],
                               torch.tensor([3.0, torch.exp(torch.tensor(-3.0)) - 1],
                                            dtype=torch.float64))
    assert paper.informative(x).tolist() == [True, False]
    assert all(p.dtype == torch.float64 for p in (paper.A, paper.process_cov, paper.initial_cov))


@pytest.mark.parametrize("name", ["paper", "linear"])
def test_analytic_jacobians_equal_autograd(name):
    sys = systems.build(name)
    g = torch.Generator().manual_seed(0)
    x = 2.0 * torch.randn(64, sys.state_dim, generator=g, dtype=torch.float64) + 1.0
    u = torch.randn(64, sys.input_dim, generator=g, dtype=torch.float64)
    torch.testing.assert_close(sys.jac_f(x, u), _batched_jacobian(sys.f, x, u))
    torch.testing.assert_close(sys.jac_h(x, u), _batched_jacobian(sys.h, x, u))


def test_coordinate_forms_equal_f_and_h():
    """f_rows / h_rows (what the compiled kernels call) equal f / h: the overrides of the
    built-in systems and the default of a user's system (stack, call, split)."""
    from custom_system import DampedPendulum

    g = torch.Generator().manual_seed(1)
    for sys in (systems.build("paper"), systems.build("linear"), DampedPendulum()):
        x = 2.0 * torch.randn(16, sys.state_dim, generator=g, dtype=torch.float64) + 1.0
        u = torch.randn(16, sys.input_dim, generator=g, dtype=torch.float64)
        rows = list(x.unbind(-1))
        torch.testing.assert_close(torch.stack(sys.f_rows(rows, u), -1), sys.f(x, u), rtol=0, atol=1e-14)
        torch.testing.assert_close(torch.stack(sys.h_rows(rows, u), -1), sys.h(x, u), rtol=0, atol=1e-14)


def test_default_jacobians_come_from_autodiff():
    from custom_system import DampedPendulum

    sys = DampedPendulum()
    x = torch.tensor([[0.3, -0.2]], dtype=torch.float64)
    u = torch.zeros(1, 1, dtype=torch.float64)
    expected_f = torch.tensor([[[1.0, 0.1], [-0.1 * torch.cos(torch.tensor(0.3)), 1 - 0.05]]],
                              dtype=torch.float64)
    torch.testing.assert_close(sys.jac_f(x, u), expected_f)
    torch.testing.assert_close(sys.jac_h(x, u),
                               torch.tensor([[[torch.cos(torch.tensor(0.3)), 0.0]]],
                                            dtype=torch.float64))


def test_make_with_overrides():
    sys = systems.build("paper", process_var=0.1, measurement_var=0.5)
    torch.testing.assert_close(sys.process_cov, 0.1 * torch.eye(3, dtype=torch.float64))
    assert float(sys.measurement_cov) == 0.5


def test_unknown_system_name_lists_the_registered_ones():
    with pytest.raises(UnknownNameError, match="unknown system 'papr'.*linear, paper"):
        systems.build("papr")


def test_unknown_override_key_is_named():
    with pytest.raises(ConfigError, match="procss_var"):
        systems.build("paper", procss_var=0.1)


@pytest.mark.parametrize(
    "overrides,needle",
    [
        ({"process_var": -0.2}, "process_cov: must be positive definite"),
        ({"measurement_var": 0.0}, "measurement_cov: must be positive definite"),
        ({"initial_var": float("nan")}, "initial_cov: contains NaN"),
        ({"A": [[1.0, 0.0], [0.0, 1.0]]}, r"A: expected shape \(3, 3\)"),
    ],
)
def test_bad_paper_config_values_are_refused(overrides, needle):
    with pytest.raises((CovarianceError, ConfigError, ValueError), match=needle):
        systems.build("paper", **overrides)


@pytest.mark.parametrize(
    "overrides,needle",
    [
        ({"process_cov": [[0.1, 0.0], [0.0, -0.1]]}, "process_cov: must be positive definite"),
        ({"process_cov": [[0.1, 0.05], [0.0, 0.1]]}, "process_cov: not symmetric"),
        ({"measurement_cov": [[0.2, 0.0]]}, "measurement_cov: expected shape"),
        ({"B": [[1.0], [0.0], [2.0]]}, "B: expected shape"),
    ],
)
def test_bad_linear_config_values_are_refused(overrides, needle):
    with pytest.raises((CovarianceError, ConfigError), match=needle):
        systems.build("linear", **overrides)


def test_a_new_system_is_a_class_and_a_yaml_file(tmp_path, monkeypatch):
    conf = tmp_path / "conf"
    shutil.copytree(config.config_dir(), conf)
    (conf / "system" / "pendulum.yaml").write_text(
        "_target_: custom_system.DampedPendulum\nname: pendulum\ndt: 0.1\ndamping: 0.5\n"
        "process_var: 0.01\nmeasurement_var: 0.05\n"
    )
    monkeypatch.setenv("DEEPKSOC_CONFIG_DIR", str(conf))
    assert "pendulum" in systems.available()
    sys = systems.build("pendulum", damping=0.2)
    assert sys.damping == 0.2
    mean, cov = EKF.step(sys, sys.initial_mean[None], sys.initial_cov[None],
                         torch.zeros(1, 1, dtype=torch.float64),
                         torch.tensor([[0.4]], dtype=torch.float64))
    assert mean.shape == (1, 2) and cov.shape == (1, 2, 2)


def test_target_that_is_not_a_system_is_refused():
    with pytest.raises(ConfigError, match="not a deepksoc System"):
        systems.build({"_target_": "collections.OrderedDict"})


def test_missing_target_is_refused():
    with pytest.raises(ConfigError, match="_target_"):
        systems.build({"name": "x"})


# -- a user system's identity and an added config folder (issue 25) -------------------------

PENDULUM_YAML = ("_target_: custom_system.DampedPendulum\nname: pendulum\ndt: 0.1\n"
                 "damping: 0.2\nprocess_var: 0.01\nmeasurement_var: 0.05\n")


@pytest.fixture
def pendulum_folder(tmp_path, monkeypatch):
    """A folder holding only system/pendulum.yaml, as DEEPKSOC_CONFIG_DIR: added configs."""
    (tmp_path / "mine" / "system").mkdir(parents=True)
    (tmp_path / "mine" / "system" / "pendulum.yaml").write_text(PENDULUM_YAML)
    monkeypatch.setenv("DEEPKSOC_CONFIG_DIR", str(tmp_path / "mine"))
    return tmp_path / "mine"


def test_a_systems_identity_holds_every_constructor_argument(pendulum_folder):
    """dt and damping are the pendulum's own parameters, which System's fields do not hold:
    built with others, the same name and the same covariances are another system."""
    fitted = systems.build("pendulum")
    assert fitted.params()["arguments"] == {"name": "pendulum", "dt": 0.1, "damping": 0.2,
                                            "process_var": 0.01, "measurement_var": 0.05}
    other = systems.build("pendulum", dt=0.05, damping=2.0)
    with pytest.raises(SystemMismatchError) as info:
        systems.check_recorded(fitted.params(), other, "dataset d.npz", allow=False)
    assert info.value.fields == ["arguments.damping", "arguments.dt"]
    assert ("\n  arguments.damping: 0.2 there, 2.0 here\n  arguments.dt: 0.1 there, 0.05 here"
            in str(info.value))
    systems.check_recorded(fitted.params(), systems.build("pendulum"), "dataset d.npz", allow=False)


def test_a_mismatch_lists_at_most_the_first_few_fields_one_per_line():
    record = systems.build("linear").params()
    with pytest.raises(SystemMismatchError) as info:
        systems.check_recorded(record, systems.build("paper"), "dataset d.npz", allow=False)
    lines = str(info.value).splitlines()
    assert len(info.value.fields) > recorded.SHOWN
    assert sum(line.startswith("  ") for line in lines) == recorded.SHOWN + 1  # and "… N more"
    assert all(len(line) < 400 for line in lines)


def test_a_file_rebuilds_the_system_it_records(pendulum_folder):
    made = systems.build("pendulum", damping=0.7)
    again = systems.from_record(made.params(), "dataset d.npz")
    assert type(again).__name__ == "DampedPendulum" and again.damping == 0.7
    assert again.params() == made.params()


def test_a_composition_is_served_again_only_while_its_files_are_unchanged(pendulum_folder):
    """compose keeps what it composed: the same config and overrides give an equal config that
    is not the same object (a caller's change stays its own); an edited file, an added one or
    another override is composed afresh."""
    overrides = ["system=pendulum"]
    first = compose("simulate", overrides)
    again = compose("simulate", overrides)
    assert again == first and again is not first
    again.system.damping = 9.0
    assert compose("simulate", overrides).system.damping == 0.2
    path = pendulum_folder / "system" / "pendulum.yaml"
    path.write_text(PENDULUM_YAML.replace("damping: 0.2", "damping: 0.3"))
    assert compose("simulate", overrides).system.damping == 0.3
    (pendulum_folder / "system" / "pendulum2.yaml").write_text(PENDULUM_YAML)
    assert compose("simulate", ["system=pendulum2"]).system.damping == 0.2
    assert compose("simulate", [*overrides, "system.damping=0.5"]).system.damping == 0.5


def test_a_composition_kept_on_disk_serves_another_process_until_its_files_change(
        pendulum_folder, tmp_path, monkeypatch):
    """keep_compositions: a composition is kept as a file that a later process (here: the
    process's own memory emptied, Hydra made to fail) reads back equal; an edited config file
    composes afresh beside it; a damaged file is composed again and replaced."""
    from deepksoc import pipeline

    monkeypatch.setattr(pipeline, "_DISK", None)  # set back after the test
    monkeypatch.setattr(pipeline, "_COMPOSED", type(pipeline._COMPOSED)())
    assert pipeline.keep_compositions(tmp_path / "kept") is None  # the folder set before
    overrides = ["system=pendulum"]
    first = compose("simulate", overrides)
    kept = list((tmp_path / "kept").glob("simulate-*.pkl"))
    assert len(kept) == 1

    def no_hydra(*args, **kwargs):
        raise AssertionError("composed by Hydra, not read back")

    pipeline._COMPOSED.clear()
    with monkeypatch.context() as m:
        m.setattr("hydra.compose", no_hydra)
        again = compose("simulate", overrides)
    assert again == first and again.system.damping == 0.2
    from omegaconf import OmegaConf  # read back as composed: typed by its schema, struct

    assert OmegaConf.get_type(again) is OmegaConf.get_type(first) and OmegaConf.is_struct(again)
    path = pendulum_folder / "system" / "pendulum.yaml"
    path.write_text(PENDULUM_YAML.replace("damping: 0.2", "damping: 0.3"))
    assert compose("simulate", overrides).system.damping == 0.3
    assert len(list((tmp_path / "kept").glob("simulate-*.pkl"))) == 2
    newest = max((tmp_path / "kept").glob("simulate-*.pkl"), key=lambda p: p.stat().st_mtime_ns)
    newest.write_bytes(b"not a pickle")
    pipeline._COMPOSED.clear()
    assert compose("simulate", overrides).system.damping == 0.3
    pipeline._COMPOSED.clear()
    with monkeypatch.context() as m:
        m.setattr("hydra.compose", no_hydra)
        assert compose("simulate", overrides).system.damping == 0.3  # the file replaced
    assert pipeline.keep_compositions(None) == tmp_path / "kept"


def test_an_added_config_folder_is_seen_by_hydra_and_by_python(pendulum_folder, tmp_path):
    """Only system/pendulum.yaml in DEEPKSOC_CONFIG_DIR: deepksoc's own configs stay found."""
    assert "pendulum" in systems.available() and "paper" in systems.available()
    path, ds = steps.simulate(compose("simulate", ["system=pendulum", "data.n_traj=4",
                                                   "data.horizon=5", "compile=false",
                                                   f"out={tmp_path / 'p.npz'}"]))
    assert ds.meta["system"]["arguments"]["damping"] == 0.2
    # fit reads the system from the dataset; a configured one with other parameters is refused
    model_path, _ = steps.fit(compose("fit", [f"data_path={path}"]))
    assert models.load_model(model_path).meta["system"]["name"] == "pendulum"
    with pytest.raises(SystemMismatchError, match=r"arguments.dt: 0.1 there, 0.05 here"):
        steps.fit(compose("fit", [f"data_path={path}", "system=pendulum", "system.dt=0.05",
                                  f"out={tmp_path / 'other.pt'}"]))
