"""The catalogue of bad inputs: every way each entry point's input can be wrong, the typed
error it must raise, and a pattern its message must match (the bad thing named).

``tests/test_bad_inputs.py`` runs every case; ``tests/error_catalogue.py`` runs them too
and writes ``docs/errors.md`` (one row per case, with the message actually raised), which
a test keeps in step with this list.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import torch
from artefacts import TINY_EVAL, TINY_SEARCH, TINY_TRAIN, Artefacts, run_cli

from deepksoc import (
    _linalg,
    benchmark,
    config,
    costs,
    data,
    design,
    filters,
    info_state,
    models,
    overrides,
    pf,
    policies,
    simulate,
    systems,
)
from deepksoc.cli import demo as demo_cli
from deepksoc.errors import (
    ConfigError,
    CovarianceError,
    DatasetError,
    DesignError,
    FilterDivergenceError,
    FilterMismatchError,
    FolderInUseError,
    ModelFileError,
    NonFiniteError,
    ShapeError,
    SystemDefinitionError,
    SystemMismatchError,
    UndetectableError,
    UnknownNameError,
    UnstabilisableError,
)
from deepksoc.pipeline import compare, compose, steps, training

EKF = filters.build("ekf")
UKF = filters.build("ukf")  # conf/filter/ukf.yaml

F64 = torch.float64


class _NotAffine(filters.UKF):
    """A user's Gaussian filter whose measured mean is not affine in y."""

    update_affine_in_y = False


class CLIExit(Exception):
    """A command-line run that exited non-zero; the message is the start of its stderr."""


@dataclass(frozen=True)
class Case:
    entry: str          # the entry point
    wrong: str          # what is wrong with the input
    error: type         # the error it must raise
    match: str          # regex the message must match
    call: Callable      # call(ws) -> raises


class Workspace(Artefacts):
    """Files the cases break or feed in, built on first use in ``root``."""

    def __init__(self, root: Path):
        super().__init__(root)
        self.paper = systems.build("paper")
        self.linear = systems.build("linear")

    @cached_property
    def checkpoint(self) -> Path:
        """A KoopmanModule checkpoint as Lightning writes one (no training needed)."""
        return _save_checkpoint(_module(3, "model.latent_dim=2", "model.width=4"),
                                self.path("deep.ckpt"))

    def copy(self, src: Path, name: str, edit: Callable[[bytes], bytes] = lambda b: b) -> Path:
        out = self.path(name)
        out.write_bytes(edit(src.read_bytes()))
        return out

    def rewrite_npz(self, src: Path, name: str, edit: Callable[[dict, dict], None]) -> Path:
        """A copy of dataset ``src`` with arrays/metadata changed by ``edit(arrays, meta)``."""
        import json

        with np.load(src, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        meta = json.loads(bytes(arrays.pop("__meta__")).decode())
        edit(arrays, meta)
        out = self.path(name)
        with open(out, "wb") as fh:
            np.savez(fh, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
        return out

    def cli(self, step: str, *overrides: str) -> None:
        code, _, err = run_cli(step, *overrides, run_dir=self.path("hydra"))
        if code != 0:
            # a typed error or a refused configuration: one block, no traceback, status 2
            assert code == 2 and "Traceback" not in err, err[-2000:]
            lines = [ln.strip() for ln in err.splitlines() if ln.strip()]
            raise CLIExit(f"exit {code}: {' '.join(lines[:3])}")


# --- helpers building inputs ------------------------------------------------------------

def _save_checkpoint(module, path: Path) -> Path:
    """The checkpoint layout Lightning writes, without a Trainer."""
    import lightning

    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
                "pytorch-lightning_version": lightning.__version__}, path)
    return path


def _module(state_dim, *overrides):
    """A KoopmanModule of conf/model/deep.yaml (overrides: 'model.KEY=VALUE')."""
    from deepksoc.config import instantiate

    system = systems.build("paper" if state_dim == 3 else "linear")
    return instantiate(compose("train", list(overrides)).model, "model", _convert_="all",
                       state_dim=state_dim, input_dim=1, system=system.params())


def _batch(B=2, n=3):
    mean = torch.zeros(B, n, dtype=F64)
    cov = torch.eye(n, dtype=F64).repeat(B, 1, 1)
    u = torch.zeros(B, 1, dtype=F64)
    return mean, cov, u


def _step(**change):
    def call(ws):
        mean, cov, u = _batch()
        args = {"mean": mean, "cov": cov, "u": u, "y": None}
        for k, f in change.items():
            args[k] = f(args[k])
        EKF.step(ws.paper, args["mean"], args["cov"], args["u"], args["y"])
    return call


def _set(index, value):
    def f(t):
        t = t.clone()
        t[index] = value
        return t
    return f


def _not_pd(cov):
    cov = cov.clone()
    cov[1] = torch.diag(torch.tensor([1.0, -1.0, 1.0], dtype=F64))
    return cov


def _asym(cov):
    cov = cov.clone()
    cov[0, 0, 1] = 0.5
    return cov


def _diverging_step(ws):
    # a valid filter whose prediction overflows: x+ = A x with |x| ~ 1e300
    system = systems.build("linear", A=[[1e10, 0.0], [0.0, 0.5]])
    mean = torch.tensor([[1.0, 0.0], [1e300, 0.0]], dtype=F64)
    cov = torch.eye(2, dtype=F64).repeat(2, 1, 1)
    EKF.step(system, mean, cov, torch.zeros(2, 1, dtype=F64))


def _lqr(A=None, B=None, Q=None, R=None, **kw):
    def call(ws):
        a = torch.tensor([[1.2, 0.3], [0.0, 0.8]], dtype=F64) if A is None else torch.as_tensor(A, dtype=F64)
        b = torch.tensor([[0.0], [1.0]], dtype=F64) if B is None else torch.as_tensor(B, dtype=F64)
        q = torch.eye(2, dtype=F64) if Q is None else torch.as_tensor(Q, dtype=F64)
        r = torch.eye(1, dtype=F64) if R is None else torch.as_tensor(R, dtype=F64)
        design.lqr(a, b, q, r, **kw)
    return call


def _ce(ws):
    return data.load(ws.dataset)


def _cost():
    return costs.Cost(Q="identity", R="identity", uncertainty_weight=1.0, weighting="paper")


def _bilinear_dmd(ws) -> Path:
    """A bilinear DMD model fitted to the paper's tiny dataset."""
    path = ws.path("bilinear.pt")
    if not path.is_file():
        steps.fit(compose("fit", [f"data_path={ws.dataset}", "model=bilinear_dmd", f"out={path}"]))
    return path


def _gain_elsewhere(ws) -> Path:
    """The paper DMD model's gain, designed with out= in another folder."""
    out = ws.path("elsewhere") / "dmd.gain.pt"
    out.parent.mkdir(exist_ok=True)
    steps.design_gain(compose("design", [f"model_path={ws.dmd}", f"out={out}", "overwrite=true"]))
    return out


def _flipped_dmd(ws) -> Path:
    """The paper's DMD model with the input's effect on x̂ flipped: its design looks cheap on the
    model and runs badly on the real CE dynamics."""
    m = models.load_model(ws.dmd)
    B = m.B.clone()
    B[:3] = -B[:3]
    bad = models.DMDModel(3, 1, observables=[], constant=True, A=m.A.clone(), B=B)
    return models.save_model(bad, ws.path("flipped.pt"), m.meta)


def _finite_horizon_gain(ws, horizon: int) -> Path:
    """The finite-horizon read-out of the bilinear model, ``horizon`` steps."""
    gain = ws.path(f"bilinear-fh{horizon}.gain.pt")
    steps.design_gain(compose("design", [f"model_path={_bilinear_dmd(ws)}", f"out={gain}",
                                         "design.readout=finite_horizon", "overwrite=true",
                                         f"design.finite_horizon.horizon={horizon}"]))
    return gain


def _finite_horizon_tail(ws, horizon: int, scaled: bool = False) -> list[str]:
    """The overrides of a lookahead (paper's plant) on the bilinear model's finite-horizon
    value of ``horizon`` steps (``scaled``: its file's gains doubled, the rest kept)."""
    gain = _finite_horizon_gain(ws, horizon)
    if scaled:
        blob = models.load_gain(gain, model_path=_bilinear_dmd(ws))
        gain = models.save_gain(ws.path(f"bilinear-fh{horizon}-scaled.gain.pt"), blob["K"],
                                blob["P"], blob["report"], blob["cost"], blob["design"],
                                _bilinear_dmd(ws), schedule=2.0 * blob["schedule"])
    return ["+policy@policy.lookahead=lookahead", "eval.policies=[lookahead]",
            "policy.lookahead.value._target_=deepksoc.policies.lookahead.LiftedValue",
            f"+policy.lookahead.value.model={_bilinear_dmd(ws)}",
            f"+policy.lookahead.value.gain={gain}"]


def _unstabilisable_dmd(ws) -> Path:
    """A DMD model file whose lifted A has a mode at 1.5 that B cannot reach."""
    m = models.load_model(ws.dmd)
    A, B = m.A.clone(), m.B.clone()
    A[0, :] = 0.0
    A[:, 0] = 0.0
    A[0, 0] = 1.5
    B[0] = 0.0
    bad = models.DMDModel(3, 1, observables=m.observables, constant=m.constant, A=A, B=B)
    return models.save_model(bad, ws.path("unstabilisable.pt"))


def _undetectable_dmd(ws) -> Path:
    """A DMD model with one extra observable (Ψ = [η, elu(η), 1]) whose coordinate 9 is an
    unstable mode (1.5) that the input drives but nothing feeds back into η: the paper's cost,
    which weights the η block only, never sees it."""
    N = 9 + 9 + 1
    A = torch.zeros(N, N, dtype=F64)
    A[:9, :9] = 0.5 * torch.eye(9, dtype=F64)
    A[9, 9] = 1.5
    A[10:18, 10:18] = 0.5 * torch.eye(8, dtype=F64)
    A[N - 1, N - 1] = 1.0
    B = torch.zeros(N, 1, dtype=F64)
    B[:18] = 1.0
    bad = models.DMDModel(3, 1, observables=["elu"], constant=True, A=A, B=B)
    return models.save_model(bad, ws.path("undetectable.pt"))


class _BadReadout(simulate.Policy):
    """A policy claiming to be affine with a gain that fits no [η; x; 1]."""

    def __call__(self, mean, cov, true_state=None):
        return mean[:, :1]

    def affine_gain(self):
        return simulate.AffineGain(torch.zeros(1, 5, dtype=F64))


def _checkpoint_of_run(ws, max_epochs: int) -> Path:
    """The workspace's checkpoint as a training run of ``max_epochs`` epochs leaves it."""
    blob = torch.load(ws.checkpoint, weights_only=False)
    path = ws.path(f"run-of-{max_epochs}.ckpt")
    torch.save({**blob, training.RUN_KEY: {"max_epochs": max_epochs}}, path)
    return path


def _npy_as_npz(ws) -> Path:
    path = ws.path("array.npz")
    with open(path, "wb") as fh:
        np.save(fh, np.zeros(3))
    return path


def _without_plugin(choice, call: Callable) -> None:
    """``call()`` as on a machine where the plugin of ``choice`` is not installed."""
    module, package = overrides.PLUGINS[choice]
    overrides.PLUGINS[choice] = ("hydra_plugins.not_installed_here", package)
    try:
        call()
    finally:
        overrides.PLUGINS[choice] = (module, package)


def _unrecorded_dmd(ws) -> Path:
    """The session's DMD model saved without the record of its system (as one fitted in memory)."""
    return models.save_model(models.load_model(ws.dmd), ws.path("unrecorded.pt"))


def _with_config_dir(ws, files: dict[str, str], call: Callable) -> None:
    """``call()`` with DEEPKSOC_CONFIG_DIR at a fresh folder holding ``files``."""
    root = ws.path(f"conf-{len(list(ws.root.glob('conf-*')))}")
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    before = os.environ.get("DEEPKSOC_CONFIG_DIR")
    os.environ["DEEPKSOC_CONFIG_DIR"] = str(root)
    try:
        call()
    finally:
        if before is None:
            del os.environ["DEEPKSOC_CONFIG_DIR"]
        else:
            os.environ["DEEPKSOC_CONFIG_DIR"] = before


def _train(ws, *overrides):
    cfg = compose("train", [f"train.data_path={ws.dataset}", "trainer=debug", *TINY_TRAIN,
                            *overrides])
    training.train(cfg, ws.path("train"), replace=True)


def _current_timing_dmd(ws) -> Path:
    """A DMD model of the unknown gain's CE data under timing=current."""
    path = ws.path("current.pt")
    if not path.exists():
        dataset, _ = steps.simulate(compose("simulate", [
            "system=unknown_gain", "data=unknown_gain", "data.n_traj=40", "data.horizon=20",
            "timing=current", f"out={ws.path('current.npz')}"]))
        steps.fit(compose("fit", [f"data_path={dataset}", f"out={path}"]))
        steps.design_gain(compose("design", [f"model_path={path}", "cost=unknown_gain"]))
    return path


def _evaluate(ws, *overrides):
    steps.evaluate(compose("evaluate", [*TINY_EVAL, *overrides]), ws.path("eval"), replace=True)


def _plant_whose(method: str, returns: Callable):
    """A two-state plant (tests/custom_system.py's pendulum) whose ``method`` returns
    ``returns(x, u, what the method returns)`` instead, built."""
    from custom_system import DampedPendulum

    class Wrong(DampedPendulum):
        pass

    right = getattr(DampedPendulum, method)
    setattr(Wrong, method, lambda self, x, u: returns(x, u, right(self, x, u)))
    return systems.build(Wrong())


def _evaluate_into_a_folder_in_use(ws):
    """The evaluation's folder held by another live process (its lock: deepksoc._lock)."""
    import subprocess
    import sys

    folder = ws.path("busy")
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from deepksoc import "
                               "_lock; held = _lock.held(sys.argv[1], 'evaluate'); "
                               "held.__enter__(); print(flush=True); time.sleep(600)",
                               str(folder)], stdout=subprocess.PIPE, text=True)
    try:
        holder.stdout.readline()
        steps.evaluate(compose("evaluate", TINY_EVAL), folder)
    finally:
        holder.kill()
        holder.wait()


def _lookahead(ws, *overrides):
    _evaluate(ws, "system=astrom_helmersson_b05", "eval=astrom_helmersson", "timing=current",
              "cost=astrom_helmersson", "+policy@policy.lookahead=lookahead",
              "eval.policies=[lookahead]", *overrides)


def _belief_ilqg(ws, *overrides):
    _evaluate(ws, "system=astrom_helmersson_b05", "eval=astrom_helmersson", "timing=current",
              "cost=astrom_helmersson", "+policy@policy.belief_ilqg=belief_ilqg",
              "eval.policies=[belief_ilqg]", "policy.belief_ilqg.horizon=2", *overrides)


def _belief_ilqg_of_seven_states():
    """belief_ilqg compiled on a seven-state plant (beyond the unrolled kernels)."""
    from deepksoc.policies.belief_ilqg import BeliefILQG
    n = _linalg.UNROLL_MAX_DIM + 1
    system = systems.LinearSystem(A=0.9 * torch.eye(n), B=torch.ones(n, 1), C=torch.eye(1, n),
                                  process_cov=torch.eye(n), measurement_cov=torch.eye(1))
    BeliefILQG(system=system, filter=filters.build("ekf", system), cost=costs.build("paper"),
               horizon=2, iterations=1, probes=[], regularisation=1e-6, steps=[1.0],
               run_horizon=None, second_order=False, compile=True)


def _adp(ws, *overrides, option="adp"):
    _evaluate(ws, "system=astrom_helmersson_b05", "eval=astrom_helmersson", "timing=current",
              "cost=astrom_helmersson", f"+policy@policy.adp={option}", "policy.adp.horizon=3",
              "policy.adp.explore.runs=4", "policy.adp.rounds=1", "eval.policies=[adp]",
              *overrides)


def _a_torch_file(ws) -> Path:
    path = ws.path("not_a_value.pt")
    if not path.exists():
        torch.save({"format": "something else"}, path)
    return path


def _fitted_value(ws) -> Path:
    """A small fitted value of Åström–Helmersson (b0 = 0.5), 3 steps."""
    path = ws.path("value.pt")
    if not path.exists():
        from deepksoc.policies import adp
        system = systems.build("astrom_helmersson_b05")
        policy = adp.ADP.from_plant(
            system=system, filter=filters.build("ekf", system), cost=costs.build("astrom_helmersson"),
            features="monomials", feature_maps={"monomials": adp.Monomials(2)},
            explore={"scales": [1.0], "runs": 4, "seed": 0}, rounds=1, spread=0, ridge=1e-6,
            iterations=1, lookahead=dict(depth=1, nodes=3, input_max=6.0, inputs=5,
                                         inner_inputs=3, refine=0, discount=1.0), horizon=3)
        adp.save(policy, path)
    return path


def _a_file(ws, name: str) -> Path:
    path = ws.path(name)
    path.write_text("")
    return path


def _search(ws, *overrides):
    training.search(compose("search", [*TINY_SEARCH, *overrides]), ws.path("search"), replace=True)


def _simulate(ws, *overrides):
    steps.simulate(compose("simulate", ["data.n_traj=2", "data.horizon=3", "compile=false",
                                        f"out={ws.path('sim.npz')}", *overrides]))


class _Evil:
    """Unpickling this runs code: it would create the file named by its argument."""

    def __init__(self, target: str):
        self.target = target

    def __reduce__(self):
        return (Path.touch, (Path(self.target),))


def _evil_model(ws):
    target = ws.path("pwned")
    path = ws.path("evil.pt")
    torch.save({"format": "deepksoc-model", "payload": _Evil(str(target))}, path)
    try:
        models.load_model(path)
    finally:
        assert not target.exists(), "the payload ran"


def _evil_dataset(ws):
    target = ws.path("pwned-data")
    path = ws.path("evil.npz")
    np.savez(path, __meta__=np.array([_Evil(str(target))], dtype=object))
    try:
        data.load(path)
    finally:
        assert not target.exists(), "the payload ran"


def _truncate(frac):
    return lambda b: b[: int(len(b) * frac)]


def _flip(offset_frac):
    def edit(b):
        b = bytearray(b)
        i = int(len(b) * offset_frac)
        b[i] ^= 0xFF
        return bytes(b)
    return edit


def _flip_array_byte(ws, name):
    """Flip one byte inside the stored 'eta' array of a dataset (the zip stays valid)."""
    def edit(arrays, meta):
        a = arrays["eta"].copy()
        a.reshape(-1).view(np.uint8)[100] ^= 0x01
        arrays["eta"] = a
    return ws.rewrite_npz(ws.dataset, name, edit)


def _flip_model_tensor(ws):
    blob = torch.load(ws.dmd, weights_only=True)
    blob["state"]["_A"][0, 0] += 1e-9
    path = ws.path("flipped-model.pt")
    torch.save(blob, path)
    return path


def _other_version_model(ws):
    blob = torch.load(ws.dmd, weights_only=True)
    blob["format_version"] = 99
    path = ws.path("v99-model.pt")
    torch.save(blob, path)
    return path


def _gain_of_other_model(ws):
    model = ws.copy(ws.dmd, "other.pt")
    other = models.load_model(ws.linear_dmd)
    models.save_model(other, model)  # a different model under the name the gain expects
    ws.copy(models.gain_path_for(ws.dmd), "other.gain.pt")
    policies.load(model)


def _foreign_zip(ws):
    path = ws.path("foreign.npz")
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("hello.txt", "not numpy")
    data.load(path)


def _linear_checkpoint(ws) -> Path:
    """A deep checkpoint of the 2-state linear system, with its gain designed."""
    module = _module(2, "model.latent_dim=2", "model.width=4")
    with torch.no_grad():
        module.model.A_z.copy_(0.5 * torch.eye(module.model.A_z.shape[0], dtype=F64))
        module.model.B_z.fill_(1.0)
    path = _save_checkpoint(module, ws.path("linear-deep.ckpt"))
    steps.design_gain(compose("design", [f"model_path={path}", "system=linear"]))
    return path


CASES: list[Case] = [
    # EKF.step -----------------------------------------------------------------------
    Case("EKF.step", "mean with an extra dimension", ShapeError, r"mean: expected shape \(\*, 3\)",
         _step(mean=lambda m: m[..., None])),
    Case("EKF.step", "cov of another batch size", ShapeError, r"cov: expected shape \(2, 3, 3\)",
         _step(cov=lambda c: c[:1])),
    Case("EKF.step", "u of the wrong input dimension", ShapeError, r"u: expected shape \(2, 1\)",
         _step(u=lambda u: torch.zeros(2, 2, dtype=F64))),
    Case("EKF.step", "y of the wrong output dimension", ShapeError, r"y: expected shape \(2, 1\)",
         _step(y=lambda y: torch.zeros(2, 3, dtype=F64))),
    Case("EKF.step", "NaN in the mean", NonFiniteError, r"mean: contains NaN or inf at index \(1, 2\)",
         _step(mean=_set((1, 2), float("nan")))),
    Case("EKF.step", "inf in u", NonFiniteError, r"u: contains NaN or inf", _step(u=_set((0, 0), float("inf")))),
    Case("EKF.step", "NaN in y", NonFiniteError, r"y: contains NaN or inf",
         _step(y=lambda y: torch.full((2, 1), float("nan"), dtype=F64))),
    Case("EKF.step", "NaN in cov", NonFiniteError, r"cov: contains NaN or inf",
         _step(cov=_set((0, 1, 1), float("nan")))),
    Case("EKF.step", "non-symmetric cov", CovarianceError, r"cov\[0\].*symmetric", _step(cov=_asym)),
    Case("EKF.step", "cov not positive definite (one trajectory)", CovarianceError,
         r"cov\[1\].*positive definite", _step(cov=_not_pd)),
    Case("EKF.step", "prediction overflows (diverging filter)", FilterDivergenceError,
         r"1 of 2 trajectories: trajectories \[1\]", _diverging_step),
    # info_state ---------------------------------------------------------------------
    Case("info_state.encode", "mean and cov of different batch shapes", ShapeError, r"do not match",
         lambda ws: info_state.encode(torch.zeros(2, 3, dtype=F64), torch.eye(3, dtype=F64).repeat(3, 1, 1))),
    Case("info_state.encode", "NaN in cov", NonFiniteError, r"encode: cov: contains NaN",
         lambda ws: info_state.encode(torch.zeros(3, dtype=F64), torch.full((3, 3), float("nan"), dtype=F64))),
    Case("info_state.encode", "cov not positive definite (batch index named)", CovarianceError,
         r"cov\[1\] is not positive definite",
         lambda ws: info_state.encode(torch.zeros(2, 3, dtype=F64), _not_pd(torch.eye(3, dtype=F64).repeat(2, 1, 1)))),
    Case("info_state.decode", "η of a length no state dimension gives", ShapeError, r"8",
         lambda ws: info_state.decode(torch.zeros(8, dtype=F64))),
    Case("info_state.decode", "NaN in η", NonFiniteError, r"decode: eta: contains NaN",
         lambda ws: info_state.decode(torch.full((9,), float("nan"), dtype=F64))),
    Case("info_state.cost_weight", "Q not positive semi-definite", CovarianceError, r"Q: must be positive semi-definite",
         lambda ws: info_state.cost_weight(-torch.eye(3, dtype=F64))),
    Case("info_state.cost_weight", "Q not symmetric", CovarianceError, r"Q.*symmetric",
         lambda ws: info_state.cost_weight(torch.tensor([[1.0, 1.0], [0.0, 1.0]], dtype=F64))),
    Case("info_state.cost_weight", "negative uncertainty weight", CovarianceError, r"uncertainty_weight",
         lambda ws: info_state.cost_weight(torch.eye(3, dtype=F64), -1.0)),
    # design.lqr ---------------------------------------------------------------------
    Case("design.lqr", "A not square", ShapeError, r"A: expected a square matrix", _lqr(A=[[1.0, 0.0]])),
    Case("design.lqr", "B with the wrong number of rows", ShapeError, r"B: expected shape \(2, m\)",
         _lqr(B=[[1.0], [0.0], [0.0]])),
    Case("design.lqr", "Q of the wrong size", ShapeError, r"Q: expected shape \(2, 2\)", _lqr(Q=torch.eye(3))),
    Case("design.lqr", "R of the wrong size", ShapeError, r"R: expected shape \(1, 1\)", _lqr(R=torch.eye(2))),
    Case("design.lqr", "NaN in A", NonFiniteError, r"A", _lqr(A=[[float("nan"), 0.0], [0.0, 1.0]])),
    Case("design.lqr", "Q not positive semi-definite", CovarianceError, r"Q: must be positive semi-definite",
         _lqr(Q=[[1.0, 0.0], [0.0, -1.0]])),
    Case("design.lqr", "Q not symmetric", CovarianceError, r"Q.*symmetric", _lqr(Q=[[1.0, 0.5], [0.0, 1.0]])),
    Case("design.lqr", "R not positive definite (zero)", CovarianceError, r"R: must be positive definite",
         _lqr(R=[[0.0]])),
    Case("design.lqr", "discount outside (0, 1]", ConfigError, r"discount must be in \(0, 1\]", _lqr(discount=1.5)),
    Case("design.lqr", "unstabilisable (A, B)", UnstabilisableError, r"not stabilisable: the mode λ = 1\.5",
         _lqr(A=[[1.5, 0.0], [0.0, 0.5]], B=[[0.0], [1.0]])),
    Case("design.lqr", "undetectable (A, Q^1/2)", UndetectableError, r"not detectable: the mode λ = 1\.2",
         _lqr(A=[[1.2, 0.0], [0.0, 0.5]], B=[[1.0], [1.0]], Q=[[0.0, 0.0], [0.0, 1.0]])),
    Case("design.lqr", "nearly unstabilisable: absurd gain", DesignError, r"absurd design: max \|K\|",
         _lqr(A=[[3.0, 0.0], [0.0, 0.5]], B=[[1e-6], [1.0]])),
    Case("design.lqr", "constant coordinate whose row is not [e_c, 0]", DesignError, r"declared constant",
         _lqr(constant_index=0)),
    Case("design.lqr", "constant index out of range", ShapeError, r"constant_index 5", _lqr(constant_index=5)),
    # systems ------------------------------------------------------------------------
    Case("systems.make", "unknown system name", UnknownNameError, r"unknown system 'nosuch'.*registered",
         lambda ws: systems.build("nosuch")),
    Case("systems.make", "mistyped parameter", ConfigError, r"unknown key\(s\) \['procss_var'\]",
         lambda ws: systems.build("paper", procss_var=0.1)),
    Case("systems.make", "negative noise variance", CovarianceError, r"process",
         lambda ws: systems.build("paper", process_var=-0.1)),
    Case("systems.build", "a user's f returning one coordinate of two", SystemDefinitionError,
         r"f\(x, u\) on a batch of 3 .* returned shape \(3, 1\), expected \(3, 2\)",
         lambda ws: _plant_whose("f", lambda x, u, y: y[:, :1])),
    Case("systems.build", "a user's h returning float32", SystemDefinitionError,
         r"h\(x, u\) .* returned torch.float32, expected torch.float64",
         lambda ws: _plant_whose("h", lambda x, u, y: y.float())),
    Case("systems.build", "a user's f returning NaN", SystemDefinitionError,
         r"f\(x, u\) .* returned NaN or inf",
         lambda ws: _plant_whose("f", lambda x, u, y: y * float("nan"))),
    Case("systems.build", "a user's analytic jac_f of the wrong shape", SystemDefinitionError,
         r"jac_f\(x, u\) .* returned shape \(3, 2\), expected \(3, 2, 2\)",
         lambda ws: _plant_whose("jac_f", lambda x, u, J: J[:, 0])),
    Case("systems.build", "a user's f returning a numpy array", SystemDefinitionError,
         r"f\(x, u\) .* returned a ndarray, expected a torch.Tensor of shape \(3, 2\)",
         lambda ws: _plant_whose("f", lambda x, u, y: y.numpy())),
    Case("simulate", "a mistyped system parameter (with a did-you-mean)", ConfigError,
         r"system.procss_var is not a setting of system/paper.yaml .*did you mean "
         r"system.process_var\?",
         lambda ws: compose("simulate", ["system=paper", "system.procss_var=1"])),
    Case("simulate", "a setting given a word where it takes an integer", ConfigError,
         r"data.n_traj=abc: data.n_traj takes an integer, got 'abc'",
         lambda ws: compose("simulate", ["data.n_traj=abc"])),
    Case("train", "a mistyped trainer argument", ConfigError,
         r"trainer.max_epoch is not a setting of trainer/cpu.yaml .*did you mean "
         r"trainer.max_epochs\?", lambda ws: compose("train", ["trainer.max_epoch=3"])),
    Case("simulate", "a system whose class cannot be imported", ConfigError,
         r"the module 'nosuchpkg' cannot be imported: .* PYTHONPATH; `python -m` puts the "
         r"current folder on the path, a console script \(deepksoc-<step>\) does not",
         lambda ws: systems.build(compose("simulate", [
             "system=paper", "system._target_=nosuchpkg.Plant"]).system)),
    Case("systems.make", "A of the wrong shape", ConfigError, r"A: expected shape \(3, 3\), got \(1, 1\)", lambda ws: systems.build("paper", A=[[1.0]])),
    # simulate (library) ---------------------------------------------------------------
    Case("simulate.rollout", "u of the wrong shape", ShapeError, r"u",
         lambda ws: simulate.rollout(ws.paper, *_batch()[:2], torch.zeros(2, 5, dtype=F64))),
    Case("simulate.rollout", "NaN in u", NonFiniteError, r"u",
         lambda ws: simulate.rollout(ws.paper, *_batch()[:2], torch.full((2, 5, 1), float("nan"), dtype=F64))),
    Case("simulate.rollout", "Σ0 not positive definite", CovarianceError, r"cov0\[1\]",
         lambda ws: simulate.rollout(ws.paper, _batch()[0], _not_pd(_batch()[1]), torch.zeros(2, 5, 1, dtype=F64))),
    # simulate (entry point) -----------------------------------------------------------
    Case("simulate", "zero trajectories", ConfigError, r"data.n_traj", lambda ws: _simulate(ws, "data.n_traj=0")),
    Case("simulate", "negative horizon", ConfigError, r"data.horizon", lambda ws: _simulate(ws, "data.horizon=-1")),
    Case("simulate", "negative seed", ConfigError, r"data.seed", lambda ws: _simulate(ws, "data.seed=-3")),
    Case("simulate", "negative input std", ConfigError, r"std", lambda ws: _simulate(ws, "data.input.std=-1")),
    Case("simulate", "an initial mean's spread with another count than the state's", ConfigError,
         r"initial_mean.std has 4 entries.*one per state coordinate",
         lambda ws: _simulate(ws, "data.initial_mean.std=[1,1,1,1]")),
    Case("simulate", "a negative spread among an initial mean's per-coordinate ones", ConfigError,
         r"initial_mean.std must be >= 0", lambda ws: _simulate(ws, "data.initial_mean.std=[1,-1]")),
    Case("simulate", "initial covariance range with low > high", ConfigError, r"low",
         lambda ws: _simulate(ws, "data.initial_cov.low=3", "data.initial_cov.high=1")),
    Case("simulate", "mistyped key", ConfigError, r"n_trj", lambda ws: _simulate(ws, "data.n_trj=3")),
    Case("simulate", "ill-typed value", ConfigError, r"data.n_traj", lambda ws: _simulate(ws, "data.n_traj=abc")),
    Case("simulate", "unknown system", ConfigError, r"system/nosuch|nosuch", lambda ws: _simulate(ws, "system=nosuch")),
    Case("simulate", "mistyped system parameter", ConfigError, r"procss_var",
         lambda ws: _simulate(ws, "system.procss_var=1")),
    Case("simulate", "compile mode not true/false/auto", ConfigError, r"compile",
         lambda ws: _simulate(ws, "compile=sometimes")),
    Case("simulate", "closed-loop recipe without its policy", ConfigError, r"not set: data.recipe.policy.path",
         lambda ws: _simulate(ws, "data=closed_loop")),
    Case("simulate", "closed-loop recipe: n_traj not a multiple of starts", ConfigError,
         r"multiple of data.recipe.starts",
         lambda ws: _simulate(ws, "data=closed_loop", f"data.recipe.policy.path={ws.dmd}", "data.n_traj=5",
                              "data.recipe.first=1", "data.recipe.every=1", "data.recipe.starts=2")),
    Case("simulate", "closed-loop recipe: policy file missing", ModelFileError, r"no such model file",
         lambda ws: _simulate(ws, "data=closed_loop", f"data.recipe.policy.path={ws.path('none.pt')}",
                              "data.n_traj=2", "data.recipe.starts=2")),
    Case("python -m deepksoc.simulate", "mistyped key on the command line", CLIExit, r"n_trj",
         lambda ws: ws.cli("simulate", "data.n_trj=3")),
    # deepksoc.data.load ---------------------------------------------------------------
    Case("data.load", "no such file", DatasetError, r"no such dataset file", lambda ws: data.load(ws.path("none.npz"))),
    Case("data.load", "not a zip/npz at all (a text file)", DatasetError,
         r"text.npz: not a deepksoc dataset: datasets are .npz \(zip\) archives.*starts with b'hello'",
         lambda ws: data.load(ws.copy(ws.dataset, "text.npz", lambda b: b"hello"))),
    Case("data.load", "a single array saved as .npy, renamed .npz", DatasetError,
         r"not a deepksoc dataset: .*a single NumPy array \(.npy\)",
         lambda ws: data.load(_npy_as_npz(ws))),
    Case("data.load", "a zip without deepksoc metadata", DatasetError, r"not a deepksoc dataset", _foreign_zip),
    Case("data.load", "truncated file", DatasetError, r"unreadable or truncated",
         lambda ws: data.load(ws.copy(ws.dataset, "trunc.npz", _truncate(0.6)))),
    Case("data.load", "bit-flipped array (zip intact)", DatasetError, r"checksum mismatch in array 'eta'",
         lambda ws: data.load(_flip_array_byte(ws, "flip.npz"))),
    Case("data.load", "another format version", DatasetError, r"format version 0.*regenerate",
         lambda ws: data.load(ws.rewrite_npz(ws.dataset, "v0.npz",
                                             lambda a, m: m.__setitem__("format_version", 0)))),
    Case("data.load", "arrays that disagree with the metadata", DatasetError, r"array 'u' has shape",
         lambda ws: data.load(ws.rewrite_npz(ws.dataset, "short.npz",
                                             lambda a, m: a.__setitem__("u", a["u"][:, :-1])))),
    Case("data.load", "a pickle payload (code) inside", DatasetError, r"unreadable", _evil_dataset),
    # models.load_model / policies.load ------------------------------------------------
    Case("models.load_model", "no such file", ModelFileError, r"no such model file",
         lambda ws: models.load_model(ws.path("none.pt"))),
    Case("models.load_model", "truncated model file", ModelFileError, r"truncated, corrupted",
         lambda ws: models.load_model(ws.copy(ws.dmd, "trunc.pt", _truncate(0.5)))),
    Case("models.load_model", "corrupted parameters (checksum)", ModelFileError, r"checksum mismatch",
         lambda ws: models.load_model(_flip_model_tensor(ws))),
    Case("models.load_model", "another model format version", ModelFileError, r"format version 99",
         lambda ws: models.load_model(_other_version_model(ws))),
    Case("models.load_model", "a pickle payload (code) inside", ModelFileError, r"contain code", _evil_model),
    Case("models.load_model", "a dataset passed as a model", ModelFileError, r"a dataset, not a model.*deepksoc.fit",
         lambda ws: models.load_model(ws.dataset)),
    Case("models.load_model", "checkpoint of another model class", ModelFileError, r"another model class",
         lambda ws: (torch.save({"state_dict": {}, "hyper_parameters": {"lr": 1}}, ws.path("x.ckpt")),
                     models.load_model(ws.path("x.ckpt")))),
    Case("models.load_model", "truncated checkpoint", ModelFileError, r"truncated, corrupted",
         lambda ws: models.load_model(ws.copy(ws.checkpoint, "trunc.ckpt", _truncate(0.5)))),
    Case("policies.load", "a gain file written away from its model (out=)", ModelFileError,
         r"designed for the model dmd.pt, which is not beside it.*policies.load\(<model>, gain=",
         lambda ws: policies.load(_gain_elsewhere(ws))),
    Case("policies.load", "no such model", ModelFileError, r"no such model file",
         lambda ws: policies.load(ws.path("none.pt"))),
    Case("policies.load", "model without a designed gain", ModelFileError, r"run the design step",
         lambda ws: policies.load(ws.copy(ws.dmd, "nogain.pt"))),
    Case("policies.load", "gain designed for another model", ModelFileError, r"designed for another model",
         _gain_of_other_model),
    Case("policies.load", "gain file truncated", ModelFileError, r"gain",
         lambda ws: (ws.copy(ws.dmd, "tg.pt"),
                     ws.copy(models.gain_path_for(ws.dmd), "tg.gain.pt", _truncate(0.5)),
                     policies.load(ws.path("tg.pt")))),
    # design (entry point) -------------------------------------------------------------
    Case("design", "model_path not given", ConfigError, r"required value\(s\) not set: model_path",
         lambda ws: steps.design_gain(compose("design", []))),
    Case("design", "model file missing", ModelFileError, r"no such model file",
         lambda ws: steps.design_gain(compose("design", [f"model_path={ws.path('none.pt')}"]))),
    Case("design", "unstabilisable lifted model", UnstabilisableError, r"not stabilisable.*1\.5",
         lambda ws: steps.design_gain(compose("design", [f"model_path={_unstabilisable_dmd(ws)}", "system=paper"]))),
    Case("design", "undetectable lifted model (an unstable mode the cost never sees)", UndetectableError,
         r"not detectable: the mode λ = 1\.5",
         lambda ws: steps.design_gain(compose("design", [f"model_path={_undetectable_dmd(ws)}", "system=paper"]))),
    Case("design", "unknown cost", ConfigError, r"cost=nosuch: no option 'nosuch'.*options: .*paper, reference",
         lambda ws: compose("design", ["cost=nosuch"])),
    Case("design", "weighting not paper or reference", ConfigError,
         r"cost.weighting must be one of \['paper', 'reference'\], got 'papr'",
         lambda ws: steps.design_gain(compose("design", [f"model_path={ws.dmd}", "cost.weighting=papr"]))),
    Case("design", "R not positive definite", CovarianceError, r"cost.R: must be positive definite",
         lambda ws: steps.design_gain(compose("design", [f"model_path={ws.dmd}", "cost.R=[[0.0]]"]))),
    Case("design", "Q of the wrong size", ShapeError, r"cost.Q: expected shape \(3, 3\), got \(2, 2\)",
         lambda ws: steps.design_gain(compose("design", [f"model_path={ws.dmd}", "cost.Q=[[1,0],[0,1]]"]))),
    Case("design", "negative uncertainty weight", ConfigError, r"cost.uncertainty_weight must be a finite number >= 0",
         lambda ws: steps.design_gain(compose("design", [f"model_path={ws.dmd}",
                                                         "cost.uncertainty_weight=-1"]))),
    Case("design", "discount outside (0, 1]", ConfigError, r"discount must be in \(0, 1\]",
         lambda ws: steps.design_gain(compose("design", [f"model_path={ws.dmd}", "design.discount=2"]))),
    Case("design", "a key the cost does not take", ConfigError, r"cost.terminal is not a setting of cost/paper.yaml",
         lambda ws: steps.design_gain(compose("design", [f"model_path={ws.dmd}", "+cost.terminal=1"]))),
    Case("design", "read-out not lqr, sdre, ilqr or finite_horizon", ConfigError,
         r"design.readout.*sdr.*(lqr|sdre)",
         lambda ws: steps.design_gain(compose("design", [f"model_path={ws.dmd}", "design.readout=sdr"]))),
    Case("design", "SDRE fallback not frozen, previous or error", ConfigError,
         r"design.sdre.fallback.*nearest",
         lambda ws: steps.design_gain(compose("design", [f"model_path={ws.dmd}", "design.readout=sdre",
                                                         "design.sdre.fallback=nearest"]))),
    Case("design", "a design whose CE rollout departs from its model's prediction, design.strict=true",
         DesignError, r"its CE rollout costs .*refused \(design.strict=true\)",
         lambda ws: steps.design_gain(compose("design", [f"model_path={_flipped_dmd(ws)}",
                                                         "design.strict=true"]))),
    Case("design", "finite horizon of zero steps", ConfigError,
         r"design.finite_horizon.horizon must be a positive integer",
         lambda ws: steps.design_gain(compose("design", [f"model_path={ws.dmd}",
                                                         "design.readout=finite_horizon",
                                                         "design.finite_horizon.horizon=0"]))),
    Case("evaluate", "an SDRE read-out told to refuse a belief with no stabilising solution",
         UnstabilisableError, r"ce_sdre: trajectory 0 has no stabilising Riccati solution",
         lambda ws: _evaluate(ws, "system=unknown_gain", "eval.x0=prior", "eval.policies=[ce_sdre]",
                              "policy.ce_sdre.fallback=error", "system.initial_mean=[0.0,0.0]")),
    Case("evaluate", "a finite-horizon read-out run longer than its horizon", ConfigError,
         r"designed for a horizon of 2 steps \(design.finite_horizon.horizon\), asked for step 3",
         lambda ws: _evaluate(ws, f"+eval.models.fh={_finite_horizon_gain(ws, 2)}",
                              "eval.policies=[ce_lqr]")),
    Case("evaluate", "mpc: a bilinear model for the lifted terminal cost", ConfigError,
         r"policy.mpc.model .*: a bilinear bilinear_dmd model; the terminal cost-to-go",
         lambda ws: _evaluate(ws, "eval.policies=[mpc]", "policy.mpc.terminal=lifted",
                              f"policy.mpc.model={_bilinear_dmd(ws)}")),
    Case("models.fit_bilinear_dmd", "inputs that excite nothing (u identically zero)", ConfigError,
         r"bilinear DMD: the regressors have rank .*one involves u\[0\]",
         lambda ws: models.fit_bilinear_dmd(_ce(ws).eta, torch.zeros_like(_ce(ws).u),
                                            observables=[], constant=True, ridge=0.0, scale=True)),
    Case("scheduled.SDRE", "a frozen-point gain of the wrong shape", ShapeError,
         r"K_frozen has shape \(1, 2\), the model needs \(1, 10\)",
         lambda ws: config.instantiate(compose("design", []).design.sdre, "design.sdre",
                                       model=models.load_model(_bilinear_dmd(ws)), cost=_cost(),
                                       K_frozen=torch.zeros(1, 2), discount=None)),
    # fit (DMD entry point) ------------------------------------------------------------
    Case("fit", "data_path not given", ConfigError, r"not set: data_path", lambda ws: steps.fit(compose("fit", []))),
    Case("fit", "unknown observable", ConfigError, r"model.observables: unknown \['cube'\]",
         lambda ws: steps.fit(compose("fit", [f"data_path={ws.dataset}", "model.observables=[cube]"]))),
    Case("fit", "deep model group given to the DMD fit", ConfigError, r"(?s)model/deep.*not in 'DMDSchema'",
         lambda ws: steps.fit(compose("fit", [f"data_path={ws.dataset}", "model=deep"]))),
    Case("fit", "dataset missing", DatasetError, r"no such dataset file",
         lambda ws: steps.fit(compose("fit", [f"data_path={ws.path('none.npz')}"]))),
    # train (entry point) --------------------------------------------------------------
    Case("train", "an objective that is no metric of the run", ConfigError,
         r"train.objective=val_loss: one of val_multistep, val_realised_cost",
         lambda ws: _train(ws, "train.objective=val_loss")),
    Case("train", "the closed-loop objective with the closed-loop validation off", ConfigError,
         r"train.objective=val_realised_cost: no closed_loop callback runs",
         lambda ws: _train(ws, "train.objective=val_realised_cost",
                           "callbacks.closed_loop.every_n_epochs=0")),
    Case("train", "closed-loop validation on no seeds", ConfigError,
         r"callbacks.closed_loop.n_seeds must be a positive integer, got 0",
         lambda ws: _train(ws, "callbacks.closed_loop.n_seeds=0")),
    Case("train", "closed-loop validation from neither zero nor the prior", ConfigError,
         r"callbacks.closed_loop.x0 must be one of \['zero', 'prior'\], got 'origin'",
         lambda ws: _train(ws, "callbacks.closed_loop.x0=origin")),
    Case("search", "the closed-loop validation of a deep model added to a policy search",
         ConfigError, r"callbacks.closed_loop: the closed-loop validation judges the controller "
         r"of a deep Koopman model; only python -m deepksoc.train gives it",
         lambda ws: training.search(compose("search", [*TINY_SEARCH, "+callbacks.closed_loop={"
                                                      "_target_: deepksoc.pipeline.validation."
                                                      "ClosedLoopValidation, every_n_epochs: 1, "
                                                      "n_seeds: 2, seed: 0, horizon: 5, x0: zero, "
                                                      "divergence_bound: null, diverged_cost: 1e4}"]),
                                    ws.path("search-cl"), replace=True)),
    Case("train", "DMD model group given to the trainer", ConfigError, r"(?s)model/dmd.*not in 'DeepSchema'",
         lambda ws: _train(ws, "model=dmd")),
    Case("train", "horizon longer than the trajectories", ConfigError, r"model.horizon=50 exceeds",
         lambda ws: _train(ws, "model.horizon=50")),
    Case("train", "validation fraction outside (0, 1)", ConfigError, r"datamodule.val_fraction",
         lambda ws: _train(ws, "datamodule.val_fraction=1.5")),
    Case("train", "zero batch size", ConfigError, r"datamodule.batch_size",
         lambda ws: _train(ws, "datamodule.batch_size=0")),
    Case("train", "batches of neither windows nor trajectories", ConfigError,
         r"datamodule.batch_by",
         lambda ws: _train(ws, "datamodule.batch_by=episodes")),
    Case("train", "unknown activation", ConfigError, r"(?s)'swish'.*model.activation",
         lambda ws: _train(ws, "model.activation=swish")),
    Case("train", "precision Lightning does not know", ConfigError, r"trainer.precision=48-true",
         lambda ws: _train(ws, "trainer.precision=48-true")),
    Case("train", "callbacks without a ModelCheckpoint", ConfigError, r"no ModelCheckpoint",
         lambda ws: _train(ws, "~callbacks.model_checkpoint")),
    Case("train", "negative latent size", ConfigError, r"model.latent_dim", lambda ws: _train(ws, "model.latent_dim=-1")),
    Case("train", "mistyped key", ConfigError, r"latnt_dim", lambda ws: _train(ws, "model.latnt_dim=4")),
    Case("train", "ill-typed value", ConfigError, r"model.latent_dim", lambda ws: _train(ws, "model.latent_dim=abc")),
    Case("train", "dataset of another system (named: the η dimension differs)", SystemMismatchError,
         r"linear.npz was made for system 'linear', the configured system is 'paper'",
         lambda ws: _train(ws, "system=paper", f"train.data_path={ws.linear_dataset}")),
    Case("train", "dataset file missing", DatasetError, r"no such dataset file",
         lambda ws: _train(ws, f"train.data_path={ws.path('none.npz')}")),
    Case("train", "half-precision parameters", ConfigError, r"trainer.precision=16-true keeps A and B",
         lambda ws: _train(ws, "trainer.precision=16-true")),
    Case("train", "resume from a missing checkpoint", ModelFileError, r"train.resume: no such checkpoint",
         lambda ws: _train(ws, f"train.resume={ws.path('none.ckpt')}")),
    Case("train", "resume from a checkpoint of other settings", ModelFileError, r"latent_dim: checkpoint 2 vs",
         lambda ws: _train(ws, f"train.resume={ws.checkpoint}", "model.latent_dim=3")),
    Case("python -m deepksoc.train", "mistyped key on the command line", CLIExit, r"latnt_dim",
         lambda ws: ws.cli("train", "model.latnt_dim=4")),
    # evaluate (entry point) -----------------------------------------------------------
    Case("evaluate", "unknown policy", ConfigError, r"eval.policies: unknown policy 'greedy'",
         lambda ws: _evaluate(ws, "eval.policies=[greedy]")),
    Case("evaluate", "an out_dir another run is writing into", FolderInUseError,
         r"the folder \S*/busy is being written by another run \(pid \d+ on ",
         _evaluate_into_a_folder_in_use),
    Case("evaluate", "zero seeds", ConfigError, r"n_seeds", lambda ws: _evaluate(ws, "eval.n_seeds=0")),
    Case("evaluate", "a negative first seed (a noise stream's key)", ConfigError,
         r"eval.seed must be a non-negative integer, got -1", lambda ws: _evaluate(ws, "eval.seed=-1")),
    Case("evaluate", "zero horizon", ConfigError, r"horizon", lambda ws: _evaluate(ws, "eval.horizon=0")),
    Case("evaluate", "unknown initial-state rule", ConfigError, r"(?s)'random'.*eval.x0",
         lambda ws: _evaluate(ws, "eval.x0=random")),
    Case("evaluate", "Q not positive semi-definite", CovarianceError, r"cost.Q: must be positive semi-definite",
         lambda ws: _evaluate(ws, "cost.Q=[[-1,0,0],[0,1,0],[0,0,1]]")),
    Case("evaluate", "R not positive definite", CovarianceError, r"cost.R: must be positive definite",
         lambda ws: _evaluate(ws, "cost.R=0")),
    Case("evaluate", "Q of another state size", ShapeError, r"cost.Q: expected shape \(3, 3\), got \(2, 2\)",
         lambda ws: _evaluate(ws, "cost.Q=[[1,0],[0,1]]")),
    Case("evaluate", "a policy node that builds no Policy", ConfigError,
         r"policy.odd: builtins.dict built a dict, not a deepksoc Policy",
         lambda ws: _evaluate(ws, "+policy.odd._target_=builtins.dict", "eval.policies=[odd]")),
    Case("evaluate", "mistyped key", ConfigError, r"n_seed\b", lambda ws: _evaluate(ws, "eval.n_seed=3")),
    Case("evaluate", "model file missing", ModelFileError, r"no such model file",
         lambda ws: _evaluate(ws, f"eval.model={ws.path('none.pt')}")),
    Case("evaluate", "model of another system (dimension mismatch)", ConfigError,
         r"state dimension 2, system 'paper' has 3",
         lambda ws: _evaluate(ws, "system=paper", f"eval.model={ws.linear_dmd}")),
    Case("evaluate", "checkpoint of another system (dimension mismatch)", ConfigError, r"state dimension 2",
         lambda ws: _evaluate(ws, "system=paper", f"eval.model={_linear_checkpoint(ws)}")),
    Case("python -m deepksoc.evaluate", "model file missing on the command line", CLIExit, r"no such model file",
         lambda ws: ws.cli("evaluate", f"eval.model={ws.path('none.pt')}")),
]


def _benchmark(ws, *overrides):
    """benchmark.run of the benchmark config composed with ``overrides``, into the workspace."""
    return benchmark.run(compose("benchmark", list(overrides)).benchmark, ws.path("b"))


def _kept_in(folder):
    """A composition with compositions kept in ``folder`` (the benchmark's compose_cache), the
    setting put back after it."""
    from deepksoc import pipeline

    kept = pipeline.keep_compositions(folder)
    try:
        pipeline._COMPOSED.clear()  # composed afresh, not served from this process's memory
        compose("benchmark", ["benchmark=astrom_helmersson_b05"])
    finally:
        pipeline.keep_compositions(kept)


def _not_a_folder(ws):
    path = ws.path("a_file")
    path.write_text("not a folder")
    return path


def _mpc(ws, *overrides):
    _evaluate(ws, "eval.policies=[mpc]", "policy.mpc.horizon=2", "policy.mpc.iterations=1",
              "policy.mpc.compile=false", *overrides)


CASES += [
    # the belief-space MPC (eval.policies=[...,mpc], conf/policy/mpc) ------------------------
    Case("evaluate: mpc", "zero horizon", ConfigError, r"policy.mpc.horizon must be a positive integer",
         lambda ws: _mpc(ws, "policy.mpc.horizon=0")),
    Case("evaluate: mpc", "negative iterations", ConfigError, r"policy.mpc.iterations must be a non-negative",
         lambda ws: _mpc(ws, "policy.mpc.iterations=-1")),
    Case("evaluate: mpc", "unknown terminal cost", ConfigError, r"policy.mpc.terminal must be one of .*'tail'",
         lambda ws: _mpc(ws, "policy.mpc.terminal=tail")),
    Case("evaluate: mpc", "unknown start", ConfigError, r"policy.mpc.starts must be one of .*'random'",
         lambda ws: _mpc(ws, "policy.mpc.starts=[warm,random]")),
    Case("evaluate: mpc", "no start at all", ConfigError, r"policy.mpc.starts: at least one",
         lambda ws: _mpc(ws, "policy.mpc.starts=[]")),
    Case("evaluate: mpc", "lifted terminal without a model", ConfigError,
         r"policy.mpc.terminal=lifted needs policy.mpc.model", lambda ws: _mpc(ws, "policy.mpc.terminal=lifted")),
    Case("evaluate: mpc", "a model with another terminal", ConfigError,
         r"policy.mpc.model is only read with policy.mpc.terminal=lifted",
         lambda ws: _mpc(ws, f"policy.mpc.model={ws.dmd}")),
    Case("evaluate: mpc", "lifted terminal of another system's model", ConfigError,
         r"policy.mpc.model .*state dimension 2",
         lambda ws: _mpc(ws, "policy.mpc.terminal=lifted", f"policy.mpc.model={ws.linear_dmd}")),
    Case("evaluate: mpc", "bounds the wrong way round", ConfigError,
         r"policy.mpc.u_min must be below policy.mpc.u_max",
         lambda ws: _mpc(ws, "policy.mpc.u_min=1", "policy.mpc.u_max=-1")),
    Case("evaluate: mpc", "random starts without a scale", ConfigError, r"policy.mpc.random_scale must be",
         lambda ws: _mpc(ws, "policy.mpc.random_starts=2", "policy.mpc.random_scale=0")),
    Case("evaluate: mpc", "negative uncertainty weight (the cost's)", ConfigError, r"cost.uncertainty_weight",
         lambda ws: _mpc(ws, "cost.uncertainty_weight=-1")),
    Case("evaluate: mpc", "mistyped key", ConfigError, r"horizn", lambda ws: _mpc(ws, "policy.mpc.horizn=3")),
    Case("evaluate: mpc", "an added key the MPC does not take", ConfigError, r"policy.mpc.horizn is not a setting.*did you mean policy.mpc.horizon\?",
         lambda ws: _mpc(ws, "+policy.mpc.horizn=3")),
]


def _ukf(**params):
    def call(ws):
        mean, cov, u = _batch()
        filters.UKF(**{"alpha": 1.0, "beta": 2.0, "kappa": 0.0, **params}).step(ws.paper, mean, cov, u)
    return call


OTHER_PLANT = ("system=paper", "system.process_var=0.1")  # the paper's plant, another Σw
MISMATCH = r"(?s)made for system 'paper'.*differ in.*process_cov.*allow_system_mismatch=true"

CASES += [
    # a file of another system with the same dimensions (issue: accepted silently before) -----
    Case("fit", "dataset of another system (same dimensions)", SystemMismatchError, MISMATCH,
         lambda ws: steps.fit(compose("fit", [f"data_path={ws.dataset}", *OTHER_PLANT,
                                                f"out={ws.path('other-sys.pt')}"]))),
    Case("fit", "an existing model file fitted with other settings", ConfigError,
         r"holds a dmd model fitted with .*overwrite=true",
         lambda ws: steps.fit(compose("fit", [f"data_path={ws.dataset}", "model.ridge=0.5",
                                                f"out={ws.dmd}"]))),
    Case("train", "dataset of another system (same dimensions)", SystemMismatchError, MISMATCH,
         lambda ws: _train(ws, *OTHER_PLANT)),
    Case("design", "model of another system (same dimensions)", SystemMismatchError, MISMATCH,
         lambda ws: steps.design_gain(compose("design", [f"model_path={ws.dmd}", *OTHER_PLANT,
                                                         f"out={ws.path('other.gain.pt')}"]))),
    Case("evaluate", "model of another system (same dimensions)", SystemMismatchError, MISMATCH,
         lambda ws: _evaluate(ws, f"eval.model={ws.dmd}", *OTHER_PLANT)),
    Case("evaluate", "eval.model pointing at a dataset", ModelFileError,
         r"a dataset, not a model.*python -m deepksoc.fit data_path=",
         lambda ws: _evaluate(ws, f"eval.model={ws.dataset}")),
    Case("simulate", "closed-loop recipe: policy model of another system", SystemMismatchError, MISMATCH,
         lambda ws: _simulate(ws, "data=closed_loop", f"data.recipe.policy.path={ws.dmd}", *OTHER_PLANT,
                              "data.n_traj=2", "data.recipe.starts=2")),
    Case("policies.load", "model of another system", SystemMismatchError, r"process_cov",
         lambda ws: policies.load(ws.dmd, system=systems.build("paper", process_var=0.1))),
    # UKF.step ------------------------------------------------------------------------
    Case("UKF.step", "alpha not positive", ConfigError, r"ukf: alpha must be > 0", _ukf(alpha=0.0)),
    Case("UKF.step", "kappa leaving no sigma points (n + λ <= 0)", ConfigError, r"n \+ λ", _ukf(kappa=-3.0)),
    Case("UKF.step", "negative centre covariance weight", ConfigError, r"Wc_0 = .* < 0.*raise beta",
         _ukf(alpha=0.1, beta=0.0)),
    Case("UKF.step", "cov not positive definite (one trajectory)", CovarianceError,
         r"cov\[1\].*positive definite",
         lambda ws: UKF.step(ws.paper, _batch()[0], _not_pd(_batch()[1]), _batch()[2])),
    # filters (issue 12) ----------------------------------------------------------------
    Case("simulate", "unknown filter", ConfigError, r"filter=kf: no option 'kf'.*ekf, pf, ukf.*did you mean filter=ukf",
         lambda ws: _simulate(ws, "filter=kf")),
    Case("simulate", "UKF alpha not positive", ConfigError, r"filter \(conf/filter/ukf.yaml.*alpha must be > 0",
         lambda ws: _simulate(ws, "filter=ukf", "filter.alpha=0")),
    Case("simulate", "UKF parameters with a negative centre covariance weight", ConfigError,
         r"filter \(conf/filter/ukf.yaml.*Wc_0 = .* < 0.*raise beta",
         lambda ws: _simulate(ws, "filter=ukf", "filter.alpha=0.1", "filter.beta=0")),
    Case("simulate", "UKF parameter not a number", ConfigError, r"filter.beta must be a finite number",
         lambda ws: _simulate(ws, "filter=ukf", "filter.beta=.nan")),
    Case("evaluate", "model of another filter's data", FilterMismatchError,
         r"model .*ukf-dmd.pt\) was made with the UKF.*configured filter is the eKF.*"
         r"filter=ukf.*eval.allow_filter_mismatch=true",
         lambda ws: _evaluate(ws, f"eval.model={ws.ukf_dmd}")),
    Case("train", "dataset of another filter", FilterMismatchError,
         r"dataset .*paper-ukf.npz was made with the UKF.*configured filter is the eKF.*filter=ukf",
         lambda ws: training.train(compose("train", [f"train.data_path={ws.ukf_dataset}", "trainer=debug",
                                                     "model.horizon=3"]), ws.path("train"), replace=True)),
    Case("simulate", "closed-loop recipe: policy model of another filter", FilterMismatchError,
         r"data.recipe.policy .* was made with the eKF.*configured filter is the UKF",
         lambda ws: _simulate(ws, "data=closed_loop", f"data.recipe.policy.path={ws.dmd}", "filter=ukf",
                              "data.n_traj=2", "data.recipe.starts=2")),
    Case("evaluate", "posterior not none or pf", ConfigError, r"(?s)'kalman'.*eval.posterior",
         lambda ws: _evaluate(ws, "eval.posterior=kalman")),
    Case("evaluate", "particle filter with fewer than 2 particles", ConfigError,
         r"eval.particles must be an integer >= 2",
         lambda ws: _evaluate(ws, "eval.posterior=pf", "eval.particles=1")),
    # filter=pf: the particle filter as the policy's filter (closed loops only) -------------
    Case("evaluate", "filter=pf with fewer than 2 particles", ConfigError,
         r"filter.particles must be an integer >= 2", lambda ws: _evaluate(ws, "filter=pf", "filter.particles=1")),
    Case("evaluate", "filter=pf with a model of the eKF's data", FilterMismatchError,
         r"model .* was made with the eKF.*configured filter is the PF\(.*particles\).*"
         r"eval.allow_filter_mismatch=true",
         lambda ws: _evaluate(ws, "filter=pf", "filter.particles=8", f"eval.model={ws.dmd}")),
    Case("evaluate: mpc", "filter=pf (the MPC plans with a Gaussian filter's CE dynamics)", ConfigError,
         r"filter=pf: the particle filter has no certainty-equivalence dynamics.*filter=ekf or filter=ukf",
         lambda ws: _mpc(ws, "filter=pf", "filter.particles=8")),
    Case("evaluate: mpc", "compile neither true, false nor auto", ConfigError,
         r"policy.mpc.compile must be True, False or 'auto', got 'maybe'",
         lambda ws: _mpc(ws, "policy.mpc.compile=maybe")),
    Case("pf.bootstrap", "compile neither True, False nor 'auto'", ConfigError,
         r"compile must be True, False or 'auto', got 'yes'",
         lambda ws: pf.bootstrap(ws.paper, torch.zeros(1, 2, 1, dtype=F64),
                                 torch.zeros(1, 2, 1, dtype=F64), particles=4, seeds=[0],
                                 compile="yes")),
    Case("simulate", "filter=pf (datasets are CE rollouts)", ConfigError,
         r"filter=pf: the particle filter has no certainty-equivalence dynamics",
         lambda ws: _simulate(ws, "filter=pf")),
    Case("simulate.rollout", "the particle filter", ConfigError,
         r"filter=pf: the particle filter has no certainty-equivalence dynamics",
         lambda ws: simulate.rollout(ws.paper, *_batch()[:2], torch.zeros(2, 3, 1, dtype=F64),
                                    filter=filters.PF(particles=8))),
    Case("simulate.rollout", "a filter given by its name", ConfigError,
         r"filter: expected a deepksoc filter object, got 'ukf'.*filters.build\('ukf'\)",
         lambda ws: simulate.rollout(ws.paper, *_batch()[:2], torch.zeros(2, 3, 1, dtype=F64), filter="ukf")),
    Case("simulate.closed_loop", "a policy that is neither a Policy nor a function", ConfigError,
         r"policy: expected a deepksoc Policy or a function \(mean, cov\) -> u, got int",
         lambda ws: simulate.closed_loop(ws.paper, 3, simulate.seed_noise(ws.paper, [0], 2, truncation=None,
                                                                          x0="zero"))),
    Case("simulate.closed_loop", "an affine policy whose readout gain has the wrong size", ShapeError,
         r"policy readout: K has shape \(1, 5\), expected \(1, 13\)",
         lambda ws: simulate.closed_loop(ws.paper, _BadReadout(), simulate.seed_noise(
             ws.paper, [0], 2, truncation=None, x0="zero"))),
    Case("simulate.seed_noise", "noise draws of a version it cannot draw", ConfigError,
         r"noise draws 1: the plant's numbers can be drawn as versions \[2, 3\]",
         lambda ws: simulate.seed_noise(ws.paper, [0], 2, truncation=None, x0="prior", draws=1)),
    Case("simulate.seed_noise", "a seed that is no Philox key", ConfigError,
         r"seeds\[1\] = -3: a seed is an integer in \[0, 2\*\*64\)",
         lambda ws: simulate.seed_noise(ws.paper, [0, -3], 2, truncation=None, x0="prior")),
    Case("GaussianFilter.affine_update", "a filter whose update is not affine in y", ConfigError,
         r"UKF: its measurement update is not affine in y \(update_affine_in_y is False\)",
         lambda ws: _NotAffine(alpha=1.0, beta=2.0, kappa=0.0).affine_update(
             systems.build("astrom_helmersson_b05"),
             filters.Gaussian(torch.zeros(1, 2, dtype=F64), torch.eye(2, dtype=F64)[None]),
             torch.zeros(1, 1, dtype=F64))),
    Case("filters.from_record", "a file recording the particle filter", ConfigError,
         r"unknown recorded filter .*'pf'.*files record ekf or ukf",
         lambda ws: filters.from_record({"name": "pf", "particles": 8})),
    Case("costs.Cost", "state weight neither a number nor a square matrix", ShapeError,
         r"cost.Q: expected a number or a square matrix, got shape \(3,\)",
         lambda ws: costs.Cost(Q=[1.0, 1.0, 1.0], R="identity", uncertainty_weight=1.0, weighting="paper")),
    Case("costs.Cost", "input weight not positive definite", CovarianceError, r"cost.R: must be positive definite",
         lambda ws: costs.Cost(Q="identity", R=[[1.0, 0.0], [0.0, 0.0]], uncertainty_weight=1.0,
                               weighting="paper")),
    Case("costs.Cost", "uncertainty weight not a number", ConfigError,
         r"cost.uncertainty_weight must be a finite number >= 0, got 'big'",
         lambda ws: costs.Cost(Q="identity", R="identity", uncertainty_weight="big", weighting="paper")),
    Case("train", "filter=pf", ConfigError, r"filter=pf: the particle filter has no certainty-equivalence",
         lambda ws: _train(ws, "filter=pf")),
    Case("search", "filter=pf", ConfigError, r"filter=pf: the particle filter has no certainty-equivalence",
         lambda ws: _search(ws, "filter=pf")),
    # dual-control systems and state-dependent noise (issue 13) -----------------------------
    Case("systems.make", "light-dark: measurement-noise floor zero", ConfigError,
         r"system 'light_dark': floor must be > 0", lambda ws: systems.build("light_dark", floor=0.0)),
    Case("systems.make", "light-dark: negative slope", ConfigError,
         r"system 'light_dark': slope must be a finite number >= 0", lambda ws: systems.build("light_dark", slope=-1.0)),
    Case("systems.make", "unknown gain: zero gain drift (Σw not positive definite)", CovarianceError,
         r"system 'unknown_gain': process_cov", lambda ws: systems.build("unknown_gain", gain_drift_var=0.0)),
    Case("simulate.closed_loop", "noise drawn for a constant-Σv system, run on a state-dependent one",
         ConfigError, r"constant measurement noise, 'light_dark' has state-dependent Σv",
         lambda ws: simulate.closed_loop(systems.build("light_dark"), lambda m, c: torch.zeros(1, 2, dtype=F64),
                                         simulate.seed_noise(ws.linear, [0], 2, truncation=None, x0="zero"))),
    Case("evaluate", "unknown gain started at the origin (b = 0: no input authority)", ConfigError,
         r"x0=zero: the input of system 'unknown_gain' has no effect at the origin.*eval.x0=prior",
         lambda ws: _evaluate(ws, "system=unknown_gain", "eval.x0=zero")),
    # search (entry point) -------------------------------------------------------------
    Case("search", "window not a positive integer", ConfigError, r"search.window must be a positive integer",
         lambda ws: _search(ws, "search.window=0")),
    Case("search", "validation cost cap not positive", ConfigError, r"search.cost_cap must be a finite number > 0",
         lambda ws: _search(ws, "search.cost_cap=0")),
    Case("search", "negative burn-in", ConfigError, r"search.burn_in must be a non-negative integer, got -1",
         lambda ws: _search(ws, "search.burn_in=-1")),
    Case("search", "policy class not affine or mlp", ConfigError, r"(?s)'tree'.*search_policy.policy",
         lambda ws: _search(ws, "search_policy.policy=tree")),
    Case("search", "MLP without hidden units", ConfigError, r"policy=mlp needs width >= 1",
         lambda ws: _search(ws, "search_policy=mlp", "search_policy.width=0")),
    Case("search", "a base that is no policy option", ConfigError, r"search.base: no policy option 'ce_lq'",
         lambda ws: _search(ws, "search.base=ce_lq")),
    Case("search", "a base that reads the evaluation's horizon (a finite horizon's gains)", ConfigError,
         r"search.base: the policy option 'ce_lqr_finite_horizon' reads settings of another step",
         lambda ws: _search(ws, "search.base=ce_lqr_finite_horizon")),
    Case("search", "ratio features of a coordinate the plant lacks", ConfigError,
         r"search_policy.features.coordinates: 5 is no coordinate of a 3-state plant",
         lambda ws: _search(ws, "search_policy=mlp", "+search_policy.features={_target_: "
                            "deepksoc.policies.searched.RatioFeatures, coordinates: [5]}")),
    Case("search", "ratio features of no coordinate", ConfigError,
         r"search_policy.features.coordinates: give distinct state coordinates",
         lambda ws: _search(ws, "search_policy=mlp", "search_policy.features={_target_: "
                            "deepksoc.policies.searched.RatioFeatures, coordinates: []}")),
    Case("search", "resume from a missing checkpoint", ModelFileError, r"search.resume: no such checkpoint",
         lambda ws: _search(ws, "search.resume=/nonexistent/last.ckpt")),
    Case("search", "resume from a deep model's checkpoint", ModelFileError,
         r"search.resume: .* is not a policy-search checkpoint",
         lambda ws: _search(ws, f"search.resume={_linear_checkpoint(ws)}")),
    Case("search", "cost.Q of the wrong shape", ShapeError, r"cost.Q: expected shape \(3, 3\)",
         lambda ws: _search(ws, "cost.Q=[[1,0],[0,1]]")),
    Case("evaluate", "searched policy of another filter", FilterMismatchError,
         r"policy 'search' \(model .*best.ckpt\) was made with the eKF.*configured filter is the UKF",
         lambda ws: _evaluate(ws, f"+eval.models.search={ws.searched}", "filter=ukf")),
    # a new user's first hour (issue 25) -------------------------------------------------
    Case("evaluate", "a mistyped key appended with + (Hydra's own hint)", ConfigError,
         r"\+eval.n_seed=5: eval.n_seed is not a setting .*did you mean eval.n_seeds\?",
         lambda ws: _evaluate(ws, "+eval.n_seed=5")),
    Case("simulate", "a misspelled system", ConfigError,
         r"system=papr: no option 'papr' .*options: .*paper.*did you mean system=paper\?.*"
         r"System subclass and system/<name>.yaml",
         lambda ws: _simulate(ws, "system=papr")),
    Case("evaluate", "a system parameter without system= (the system is read from the file)",
         ConfigError, r"system.process_var=0.1: the system is read from the input file.*"
                      r"system=<name> system.process_var=0.1",
         lambda ws: _evaluate(ws, f"eval.model={ws.dmd}", "system.process_var=0.1")),
    Case("design", "no system given and a model that records none", ConfigError,
         r"system: not given, and model .*records none; give system=<name>",
         lambda ws: steps.design_gain(compose("design", [f"model_path={_unrecorded_dmd(ws)}"]))),
    Case("design", "an existing gain file of another design", ConfigError,
         r"holds a gain designed for .*uncertainty_weight': 1.0.*this design is for "
         r".*uncertainty_weight': 2.0.*overwrite=true",
         lambda ws: steps.design_gain(compose("design", [f"model_path={ws.dmd}",
                                                         "cost.uncertainty_weight=2"]))),
    Case("evaluate", "divergence bound not positive", ConfigError,
         r"divergence_bound must be a finite number > 0",
         lambda ws: _evaluate(ws, "eval.divergence_bound=0")),
    Case("evaluate", "figures neither true nor false", ConfigError,
         r"eval.figures takes true or false, got 'maybe'",
         lambda ws: _evaluate(ws, "eval.figures=maybe")),
    Case("evaluate", "a kernel cache that is a file", ConfigError,
         r"eval.kernel_cache: .*not_a_folder exists and is not a directory",
         lambda ws: _evaluate(ws, f"eval.kernel_cache={_a_file(ws, 'not_a_folder')}")),
    Case("simulate.closed_loop", "a kernel cache that is not a path", ConfigError,
         r"kernel_cache must be a directory path or null, got 5",
         lambda ws: simulate.closed_loop(ws.paper, lambda m, c: m[:, :1] * 0,
                                         simulate.seed_noise(ws.paper, [0], 2, truncation=None,
                                                             x0="prior"), kernel_cache=5)),
    Case("train", "resume that changes trainer.max_epochs", ConfigError,
         r"continues a run of trainer.max_epochs=\d+, and this one asks for 99.*Resume with",
         lambda ws: _train(ws, f"train.resume={_checkpoint_of_run(ws, max_epochs=2)}",
                           "trainer.max_epochs=99")),
    Case("config", "a folder of added configs that restates a shipped one", ConfigError,
         r"DEEPKSOC_CONFIG_DIR=.*system/paper.yaml: shipped with deepksoc too.*rename yours",
         lambda ws: _with_config_dir(ws, {"system/paper.yaml": "name: mine\n"},
                                     lambda: systems.build("paper"))),
    Case("config", "a folder with some entry points' configs but not all", ConfigError,
         r"DEEPKSOC_CONFIG_DIR=.* holds some entry points' configs \(fit\) but not .*full copy",
         lambda ws: _with_config_dir(ws, {"fit.yaml": "{}\n"}, lambda: systems.build("paper"))),
    Case("python -m deepksoc.train", "a parallel sweep without its Hydra plugin installed", CLIExit,
         r"hydra/launcher=local_parallel needs the Hydra plugin hydra-joblib-launcher.*"
         r"pip install 'deepksoc\[sweep\]'",
         lambda ws: _without_plugin(("hydra/launcher", "local_parallel"),
                                    lambda: ws.cli("train", "-m", "hydra/launcher=local_parallel"))),
    # demo (entry point) -------------------------------------------------------------
    Case("evaluate", "timing not predicted or current", ConfigError,
         r"timing=now: no option 'now' in the config group 'timing' \(options: current, predicted\)",
         lambda ws: _evaluate(ws, "timing=now")),
    Case("evaluate", "a filter's timing set to neither", ConfigError,
         r"timing: unknown decision timing 'now'",
         lambda ws: _evaluate(ws, "filter.timing=now")),
    Case("evaluate", "a model of current-timing data run with timing=predicted",
         FilterMismatchError, r"is of decision timing current .* Configure timing=current",
         lambda ws: _evaluate(ws, f"eval.model={_current_timing_dmd(ws)}",
                              "eval.policies=[ce_lqr]")),
    Case("benchmark", "an unknown problem", ConfigError,
         r"(?s)benchmark=nope.*astrom_helmersson_b05",
         lambda ws: compose("benchmark", ["benchmark=nope"])),
    Case("benchmark", "a controller that does not apply to the problem", ConfigError,
         r"benchmark.controllers: 'dual_ah' does not apply to the problem 'paper'",
         lambda ws: benchmark.run(compose("benchmark", [
             "benchmark=paper", "benchmark.controllers=[dual_ah]"]).benchmark, ws.path("b"))),
    Case("benchmark", "a compose_cache that is a file, not a folder", ConfigError,
         r"compose_cache: cannot keep compositions in .*a_file .*compose_cache=null",
         lambda ws: _kept_in(_not_a_folder(ws))),
    Case("benchmark", "workers that are no count", ConfigError,
         r"workers: a count of processes \(1 or more\) or 'auto', got 'two'",
         lambda ws: benchmark.resolve_workers("two")),
    Case("benchmark", "seeds not a positive integer", ConfigError,
         r"benchmark.n_seeds must be a positive integer",
         lambda ws: benchmark.run(compose("benchmark", [
             "benchmark=astrom_helmersson_b05", "benchmark.n_seeds=0"]).benchmark, ws.path("b"))),
    Case("evaluate", "dual_ah on a system it does not apply to", ConfigError,
         r"policy.dual_ah: the unknown-gain integrator's law .* does not apply to system 'paper'",
         lambda ws: _evaluate(ws, "+policy@policy.dual_ah=dual_ah", "eval.policies=[dual_ah]")),
    # the controllers that take the expectation over the next measurement (conf/policy/
    # lookahead.yaml, adp*.yaml, dual_mpc*.yaml) -----------------------------------------------
    Case("evaluate: lookahead", "a tree deeper than two steps", ConfigError,
         r"policy.lookahead.depth: 1 or 2 steps of branching, got 3",
         lambda ws: _lookahead(ws, "policy.lookahead.depth=3")),
    Case("evaluate: lookahead", "a discount outside (0, 1]", ConfigError,
         r"policy.lookahead.discount: in \(0, 1\], got 1.5",
         lambda ws: _lookahead(ws, "policy.lookahead.discount=1.5")),
    Case("evaluate: lookahead", "input units neither natural nor absolute", ConfigError,
         r"policy.lookahead.input_units: natural or absolute, got 'metres'",
         lambda ws: _lookahead(ws, "policy.lookahead.input_units=metres")),
    Case("evaluate: lookahead", "a candidate grid of fewer than 3 inputs", ConfigError,
         r"policy.lookahead.inputs must be an integer >= 3",
         lambda ws: _lookahead(ws, "policy.lookahead.inputs=1")),
    Case("evaluate: lookahead", "with the particle filter (no exact branch update)", ConfigError,
         r"filter=pf: the particle filter has no certainty-equivalence dynamics",
         lambda ws: _lookahead(ws, "filter=pf")),
    Case("evaluate: lookahead", "a tail value that is not a BeliefValue", ConfigError,
         r"policy.lookahead.value: expected a deepksoc.policies.lookahead.BeliefValue, got NoneType",
         lambda ws: _lookahead(ws, "policy.lookahead.value=null")),
    Case("evaluate: lookahead", "the lifted value of a model of another system",
         SystemMismatchError, r"lookahead value: model .*dmd.* system",
         lambda ws: _lookahead(ws, "policy.lookahead.value._target_=deepksoc.policies.lookahead.LiftedValue",
                               f"+policy.lookahead.value.model={ws.dmd}")),
    Case("evaluate: lookahead", "a finite-horizon lifted value shorter than the run",
         ConfigError, r"lookahead value: .*bilinear.pt was designed for a horizon of 2 steps "
         r"\(design.finite_horizon.horizon\), asked for 4 steps to go",
         lambda ws: _evaluate(ws, *_finite_horizon_tail(ws, 2))),
    Case("evaluate: lookahead", "a finite-horizon lifted value in a lookahead with no horizon",
         ConfigError, r"lookahead value: the finite-horizon design of .*bilinear.pt values s steps "
         r"to go; give the lookahead its horizon \(policy.lookahead.horizon\)",
         lambda ws: _evaluate(ws, *_finite_horizon_tail(ws, 5), "policy.lookahead.horizon=null")),
    Case("evaluate: lookahead", "a finite-horizon gain file whose gains are not its design",
         ModelFileError, r"lookahead value: the gains of .*bilinear-fh5-scaled.gain.pt are not the "
         r"finite-horizon design of .*bilinear.pt under the cost they record",
         lambda ws: _evaluate(ws, *_finite_horizon_tail(ws, 5, scaled=True))),
    Case("evaluate: lookahead", "an uncertainty weight for a finite-horizon lifted value",
         ConfigError, r"lookahead value: uncertainty_weight designs a stationary value again; the "
         r"finite-horizon value of .*bilinear.pt is its file's design \(w = 1\)",
         lambda ws: _evaluate(ws, *_finite_horizon_tail(ws, 5),
                              "+policy.lookahead.value.uncertainty_weight=2.0")),
    Case("evaluate: adp", "a feature map that is not among feature_maps", ConfigError,
         r"policy.adp.features: 'cubic' is none of policy.adp.feature_maps \(monomials\)",
         lambda ws: _adp(ws, "policy.adp.features=cubic")),
    Case("evaluate: adp", "no exploration scale", ConfigError,
         r"policy.adp.explore.scales: at least one input scale",
         lambda ws: _adp(ws, "policy.adp.explore.scales=[]")),
    Case("evaluate: adp", "a negative exploration scale", ConfigError,
         r"policy.adp.explore.scales must be a finite number > 0, got -1.0",
         lambda ws: _adp(ws, "policy.adp.explore.scales=[-1.0]")),
    Case("evaluate: adp", "an exploration centre that is neither zero nor greedy", ConfigError,
         r"policy.adp.explore.around: 'cautious' is none of zero, greedy",
         lambda ws: _adp(ws, "policy.adp.explore.around=cautious")),
    Case("evaluate: adp", "a grid coordinate spaced neither sinh nor linear", ConfigError,
         r"policy.adp.features.coordinates\[0\].spacing: sinh \(densest at 0\) or linear, got 'log'",
         lambda ws: _adp(ws, "policy.adp.features=grid",
                         "+policy.adp.feature_maps.grid._target_=deepksoc.policies.adp.BeliefGrid",
                         "+policy.adp.feature_maps.grid.coordinates=[{mean: 0, top: 1, nodes: 5, spacing: log}]")),
    Case("evaluate: adp", "a grid coordinate of neither a mean nor a standard deviation",
         ConfigError, r"policy.adp.features.coordinates\[0\]: a coordinate is \{mean: i\}",
         lambda ws: _adp(ws, "policy.adp.features=grid",
                         "+policy.adp.feature_maps.grid._target_=deepksoc.policies.adp.BeliefGrid",
                         "+policy.adp.feature_maps.grid.coordinates=[{spread: 0, top: 1, nodes: 5}]")),
    Case("evaluate: adp", "a standardised grid spaced neither by quantile nor sinh", ConfigError,
         r"policy.adp.features.spacing: 'log' is none of quantile, sinh",
         lambda ws: _adp(ws, "policy.adp.feature_maps.standardised.spacing=log",
                         option="adp_standardised")),
    Case("evaluate: adp", "a standardised grid of more nodes than its max_features", ConfigError,
         r"policy.adp.features: the grid has \d+ nodes \(x̂_0/√Σ_00 \d+, x̂_1/√Σ_11 \d+\), more "
         r"than max_features = 100",
         lambda ws: _adp(ws, "policy.adp.feature_maps.standardised.max_features=100",
                         option="adp_standardised")),
    Case("evaluate: adp", "a standardised grid's stds that is not true or false", ConfigError,
         r"policy.adp.features.stds: true or false, got 'some'",
         lambda ws: _adp(ws, "policy.adp.feature_maps.standardised.stds=some",
                         option="adp_standardised")),
    Case("evaluate: adp", "a value file that is not one", ModelFileError,
         r"not a deepksoc fitted value file|temporary file|could not read",
         lambda ws: _adp(ws, f"policy.adp.value_file={_a_torch_file(ws)}")),
    Case("evaluate: adp", "a value file fitted for another system", SystemMismatchError,
         r"fitted value .*value.pt",
         lambda ws: _adp(ws, f"policy.adp.value_file={_fitted_value(ws)}", "system=unknown_gain",
                         "cost=unknown_gain")),
    Case("evaluate: belief_ilqg", "a plan of zero steps", ConfigError,
         r"policy.belief_ilqg.horizon must be a positive integer, got 0",
         lambda ws: _belief_ilqg(ws, "policy.belief_ilqg.horizon=0")),
    Case("evaluate: belief_ilqg", "no line-search step", ConfigError,
         r"policy.belief_ilqg.steps: at least one line-search step size",
         lambda ws: _belief_ilqg(ws, "policy.belief_ilqg.steps=[]")),
    Case("evaluate: belief_ilqg", "second_order neither true nor false", ConfigError,
         r"policy.belief_ilqg.second_order: true or false, got 'yes'",
         lambda ws: _belief_ilqg(ws, "policy.belief_ilqg.second_order='yes'")),
    Case("evaluate: belief_ilqg", "compile neither true, false nor auto", ConfigError,
         r"policy.belief_ilqg.compile must be True, False or 'auto', got 'maybe'",
         lambda ws: _belief_ilqg(ws, "policy.belief_ilqg.compile=maybe")),
    Case("belief_ilqg", "compile=True on a plant beyond the unrolled kernels", ConfigError,
         r"policy.belief_ilqg.compile=True needs state and output dims <= 6 \(got n=7, p=1\); "
         r"use policy.belief_ilqg.compile=False",
         lambda ws: _belief_ilqg_of_seven_states()),
    Case("evaluate: belief_ilqg", "with the particle filter (no belief dynamics)", ConfigError,
         r"filter=pf: the particle filter has no certainty-equivalence dynamics",
         lambda ws: _belief_ilqg(ws, "filter=pf")),
    Case("evaluate: dual_mpc", "a negative probing weight", ConfigError,
         r"policy.mpc.probing must be a finite number >= 0, got -1.0",
         lambda ws: _mpc(ws, "+policy.mpc.probing=-1.0")),
    Case("benchmark", "a tuned controller of the method's (tuned by its own settings)", ConfigError,
         r"benchmark.tuned: 'soc_lqr_dmd' is not tuned by benchmark.tuned",
         lambda ws: _benchmark(ws, "benchmark=astrom_helmersson_b05", "+benchmark.tuned.soc_lqr_dmd.w=[1.0]")),
    Case("benchmark", "a tuned setting's values that are not numbers", ConfigError,
         r"benchmark.tuned.lookahead_lifted.nodes: the values tried are numbers, got 'nine'",
         lambda ws: _benchmark(ws, "benchmark=two_slope_sensor", "benchmark.tuned.lookahead_lifted.nodes=[1,nine]")),
    Case("benchmark", "a tuned grid of two settings", ConfigError,
         r"benchmark.tuned.dual_mpc: one setting is tuned at a time, got \['probing', 'horizon'\]",
         lambda ws: _benchmark(ws, "benchmark=astrom_helmersson_b05", "+benchmark.tuned.dual_mpc.horizon=[5]")),
    Case("benchmark", "deep models trained with callbacks that are no option", ConfigError,
         r"benchmark.deep_callbacks: no callbacks option 'early'; choose from .*closed_loop_best",
         lambda ws: _benchmark(ws, "benchmark=astrom_helmersson_b05", "benchmark.deep_callbacks=early")),
    Case("benchmark", "a lookahead option that is none", ConfigError,
         r"benchmark.lookahead: no policy option 'lookahead_fine' .*choose from .*lookahead_coarse",
         lambda ws: _benchmark(ws, "benchmark=astrom_helmersson_b05", "benchmark.lookahead=lookahead_fine")),
    Case("benchmark", "a lookahead tail that is no SOC design", ConfigError,
         r"benchmark.lookahead_design: 'search_mlp' is no SOC design .*choose from soc_lqr_dmd, ",
         lambda ws: _benchmark(ws, "benchmark=astrom_helmersson_b05", "benchmark.lookahead_design=search_mlp")),
    Case("benchmark", "a deep model's controller with no epochs to train it", ConfigError,
         r"benchmark.controllers: 'soc_lqr_deep' is a deep model's, and benchmark.deep_epochs=0 "
         r"trains none",
         lambda ws: benchmark.chosen_controllers(compose("benchmark", [
             "benchmark=paper", "benchmark.deep_epochs=0",
             "benchmark.controllers=[soc_lqr_deep]"]).benchmark)),
    Case("benchmark", "a deep model's training setting the train step does not have",
         ConfigError, r"train: modle.latent_dim: Key 'modle' not in 'TrainSchema'",
         lambda ws: benchmark.run(compose("benchmark", [
             "benchmark=paper", "benchmark.controllers=[soc_lqr_deep]",
             "+benchmark.train.modle.latent_dim=4"]).benchmark, ws.path("b"))),
    Case("benchmark", "the method's models made of a model that is no option", ConfigError,
         r"readout models: unknown \['edmd3'\]; choose from \['dmd', 'bilinear_dmd', 'edmd'",
         lambda ws: compare.readout_models(ws.problem(), ws.path("r"), deep_epochs=0,
                                           search_epochs=0, kinds=["edmd3"])),
    Case("evaluate", "the known-parameter floor on a system that is no integrator", ConfigError,
         r"policy.full_information: the unknown-gain integrator's law .* does not apply to "
         r"system 'paper'",
         lambda ws: _evaluate(ws, "+policy@policy.known=full_information_known_parameters",
                              "eval.policies=[known]")),
    Case("evaluate", "Åström–Helmersson's dual law with the pole unknown too", ConfigError,
         r"policy.dual_ah: the unknown-gain integrator's law .* does not apply to system "
         r"'astrom_helmersson_ab'",
         lambda ws: _evaluate(ws, "system=astrom_helmersson_ab", "cost=astrom_helmersson_ab",
                              "timing=current", "+policy@policy.dual_ah=dual_ah",
                              "eval.policies=[dual_ah]")),
    Case("evaluate", "a DP grid too coarse to mean anything", ConfigError,
         r"policy.dp.eta_nodes: 8 grid nodes are too coarse",
         lambda ws: _evaluate(ws, "system=astrom_helmersson_b05", "eval=astrom_helmersson",
                              "+policy@policy.dp=dp_ah", "policy.dp.eta_nodes=8",
                              "eval.policies=[dp]")),
    Case("evaluate", "the belief DP of (x̂, Σ) on a system of two states", ConfigError,
         r"policy.dp: the belief DP over \(x̂, Σ\) needs one state and one input; system "
         r"'unknown_gain' has 2 states",
         lambda ws: _evaluate(ws, "system=unknown_gain", "+policy@policy.dp=dp_scalar",
                              "eval.policies=[dp]")),
    Case("evaluate", "the belief DP with a discount of 1", ConfigError,
         r"policy.dp.discount: must be < 1",
         lambda ws: _evaluate(ws, "system=cubic_sensor", "+policy@policy.dp=dp_scalar",
                              "policy.dp.discount=1.0", "eval.policies=[dp]")),
    Case("evaluate", "the DP run past the horizon it was computed for", ConfigError,
         r"policy dp: computed for a horizon of 5 steps \(policy.dp.horizon\), asked for step 6",
         lambda ws: _evaluate(ws, "system=astrom_helmersson_b05", "eval=astrom_helmersson",
                              "timing=current", "+policy@policy.dp=dp_ah", "policy.dp.horizon=5",
                              "policy.dp.eta_nodes=16", "policy.dp.beta_nodes=16",
                              "eval.horizon=6", "eval.policies=[dp]")),
    Case("systems.make", "a sensor that is neither cubic nor two-slope", ConfigError,
         r"system 'cubic_sensor': sensor must be one of cubic, two_slope, got 'square'",
         lambda ws: systems.build("cubic_sensor", sensor="square")),
    Case("demo", "mistyped key", ConfigError, r"n_seed\b", lambda ws: compose("demo", ["demo.n_seed=3"])),
    Case("demo", "cost not one of conf/cost", ConfigError, r"demo.cost: no cost 'papr'; choose one of .*paper, reference",
         lambda ws: demo_cli.run(compose("demo", ["demo.cost=papr"]))),
]


def message_of(case: Case, ws: Workspace) -> str:
    """Run ``case`` and return the message of the error it raised (AssertionError if none,
    or if it is of another type)."""
    try:
        case.call(ws)
    except case.error as exc:
        return str(exc)
    raise AssertionError(f"{case.entry}: {case.wrong}: no {case.error.__name__} raised")
