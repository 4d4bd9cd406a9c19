"""The README's comparison commands run end to end at tiny sizes (scripts/compare_models.py
--prediction-only, scripts/prediction_floor.py) and agree with each other."""

import re
import sys
from pathlib import Path

import pytest

from deepksoc.cli import simulate as simulate_cli
from deepksoc.cli import train as train_cli
from deepksoc.config import compose

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import compare_models  # noqa: E402
import prediction_floor  # noqa: E402


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cmp")
    data = tmp / "d.npz"
    simulate_cli.generate(compose("simulate", ["data=many", "data.n_traj=16", "data.horizon=12",
                                               f"out={data}"]))
    cfg = compose("train", ["model.horizon=4", "model.latent_dim=2", "model.width=8",
                            "train.batch_size=32", f"train.data_path={data}", "trainer=debug"])
    return data, train_cli.train(cfg, run_dir=tmp / "run")["best"]


def _run(script, capsys, monkeypatch, *args):
    monkeypatch.setattr(sys, "argv", [script.__file__, *map(str, args)])
    capsys.readouterr()
    script.main()
    return capsys.readouterr().out


def _row(text, first):
    line = next(ln for ln in text.splitlines() if ln.startswith(f"| {first} |"))
    return [float(v) for v in re.findall(r"\d+\.\d+", line.split("|", 2)[2])]


def test_prediction_tables_of_both_scripts_agree(trained, capsys, monkeypatch):
    data, ckpt = trained
    cmp = _run(compare_models, capsys, monkeypatch, "--ckpt", ckpt, "--data", data,
               "--prediction-only", "--heldout", 60)
    floor = _run(prediction_floor, capsys, monkeypatch, "--ckpt", ckpt, "--data", data,
                 "--fit-traj", 400, "--heldout", 60)
    dmd_rms = [_row(cmp, H)[0] for H in (10, 30, 50)]
    deep_rms = [_row(cmp, H)[1] for H in (10, 30, 50)]
    # the same held-out trajectories and error in both: the DMD and deep rows match
    assert _row(floor, "DMD")[0::2] == pytest.approx(dmd_rms, abs=1e-4)
    assert _row(floor, f"deep {ckpt}")[0::2] == pytest.approx(deep_rms, abs=1e-4)
    assert "floor, linear in u" in floor and "floor, state-dependent input" in floor
