"""Shared fixtures. What several test files need is built once per session (:class:`Artefacts`:
tiny CE datasets of each filter, DMD models with their gains, a one-epoch deep checkpoint, a
policy-search checkpoint), and the systems are session objects, so that the compiled kernels,
cached per system, compile once."""

import os
from pathlib import Path

import pytest
import torch
from hypothesis import settings

# Property tests draw the same examples on every run (CI must not flake on a rare draw);
# HYPOTHESIS_PROFILE=explore draws fresh ones, e.g. when hunting for counterexamples.
settings.register_profile("ci", derandomize=True, database=None, deadline=None)
settings.register_profile("explore", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# Tests must not depend on the machine's thread count for bitwise comparisons: two threads, or
# one per worker where pytest-xdist runs the suite in parallel (make test: a worker per core).
# A test that compares with a process it starts passes this count on (OMP_NUM_THREADS).
torch.set_num_threads(1 if os.environ.get("PYTEST_XDIST_WORKER") else min(2, os.cpu_count() or 1))


# make test runs each file on one worker (--dist loadfile), handing files out in collection
# order: the heaviest first (seconds of a full run, 2026-12-25: 136, 112, 83, ... 30), so that
# the run ends on light files instead of one worker finishing a heavy one alone. A hint only:
# a file not named runs after these, in its usual order.
HEAVY_FIRST = ("test_interruptions.py", "test_concurrent_runs.py", "test_train_configs.py",
               "test_closed_loop_fused.py", "test_bad_inputs.py", "test_benchmark.py",
               "test_cli_smoke.py", "test_state_dependent_noise.py", "test_pipeline.py",
               "test_comparison_scripts.py", "test_simulate.py", "test_kernel_cache.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's order kept


# the suite's compositions kept across its runs in this checkout (deepksoc.pipeline's
# keep_compositions: a file per composition, named by the digest of every config file, the
# overrides and the code that composes): a rerun composes only what an edit changed, where
# Hydra spends ~0.1 s a composition and the suite makes hundreds; a fresh clone composes all
COMPOSITIONS = Path(__file__).resolve().parent.parent / ".pytest_cache" / "compositions"


@pytest.fixture(scope="session", autouse=True)
def kept_compositions():
    from deepksoc import pipeline

    kept = pipeline.keep_compositions(COMPOSITIONS)
    yield COMPOSITIONS
    pipeline.keep_compositions(kept)


@pytest.fixture(scope="session")
def paper():
    from deepksoc import systems

    return systems.build("paper")


@pytest.fixture(scope="session")
def linear():
    from deepksoc import systems

    return systems.build("linear")


@pytest.fixture(scope="session")
def cost():
    """The paper's cost (conf/cost/paper.yaml): Q = I, R = I, w = 1."""
    return paper_cost()


# Two code paths of the same arithmetic (the fused step and the called policy, compiled and
# eager, a trajectory alone and in a batch) round differently on another CPU: MKL and torch's
# vector loops pick kernels (vector width, fused multiply-adds, summation order) by CPU. Such
# paths are compared at this tolerance; bit for bit only where the same code runs twice.
EPS = torch.finfo(torch.float64).eps


def rounding_tolerance(steps: int, width: int, per_step: int = 8) -> float:
    """The relative gap two orderings of the same arithmetic may open over ``steps`` steps of a
    loop whose every step forms ``per_step`` sums of ``width`` terms: each sum is exact to
    width·ε relative (Higham, Accuracy and Stability, §3.1), and a loop that does not amplify
    errors accumulates them step by step. (The fused and called loops of the paper's plant
    differ by 7.1e-15 on an Intel Xeon over 30 steps, bit for bit on an AMD EPYC; the bound
    for their 13-wide gain is 6.9e-13.)"""
    return per_step * steps * width * EPS


def assert_same_to_rounding(a, b, tol: float, what: str = ""):
    """Records (B, T, ...) ``a`` equal ``b`` to ``tol`` relative to each step's largest finite
    |b| (at least 1), NaN where NaN: an entry that passes through zero is compared on the scale
    of the numbers it was computed from."""
    dims = [d for d in range(b.dim()) if d != 1]
    scale = torch.nan_to_num(b.abs(), nan=0.0, posinf=0.0).amax(dim=dims, keepdim=True).clamp(min=1.0)
    close = ((a - b).abs() <= tol * scale) | (a == b) | (a.isnan() & b.isnan())
    if not bool(close.all()):
        where = (~close).nonzero()[0].tolist()
        raise AssertionError(f"{what}: {int((~close).sum())} of {close.numel()} entries differ beyond "
                             f"{tol:.3g} of their step's scale; first at {where}: {float(a[tuple(where)])!r} "
                             f"against {float(b[tuple(where)])!r}")


def paper_cost(**changes):
    from deepksoc import config

    return config.build("cost/paper").replace(**changes) if changes else config.build("cost/paper")


def random_linear(seed: int, n: int = 3, m: int = 1, p: int = 2, radius: float = 0.95):
    """A random linear-Gaussian system with spectral radius `radius` (None: leave A as drawn)."""
    from deepksoc.systems import LinearSystem

    g = torch.Generator().manual_seed(seed)
    A = torch.randn(n, n, generator=g, dtype=torch.float64)
    if radius is not None:
        A = A * (radius / torch.linalg.eigvals(A).abs().max())
    B = torch.randn(n, m, generator=g, dtype=torch.float64)
    C = torch.randn(p, n, generator=g, dtype=torch.float64)
    Mw = torch.randn(n, n, generator=g, dtype=torch.float64)
    Mv = torch.randn(p, p, generator=g, dtype=torch.float64)
    W = Mw @ Mw.T / n + 0.05 * torch.eye(n, dtype=torch.float64)
    V = Mv @ Mv.T / p + 0.05 * torch.eye(p, dtype=torch.float64)
    return LinearSystem(A=A, B=B, C=C, process_cov=W, measurement_cov=V,
                        initial_mean=torch.zeros(n), initial_cov=torch.eye(n), name="random")


def fit_dmd(eta, u, **settings):
    """DMD with conf/model/dmd.yaml's settings (the paper's Ψ = [η; 1]), ``settings`` overriding."""
    from deepksoc import config

    return config.build("model/dmd", **settings)(eta, u)


def ce_inputs(system, n_traj, horizon, seed=0):
    """(mean0, cov0, u) drawn with the signals of conf/data/many.yaml."""
    from deepksoc import config, simulate

    return simulate.sample_ce_inputs(
        system, n_traj, horizon, input_signal=config.build("data/many.input"),
        initial_mean=config.build("data/many.initial_mean"),
        initial_cov=config.build("data/many.initial_cov"),
        generator=torch.Generator().manual_seed(seed))


def filt(name: str):
    """The filter of conf/filter/<name>.yaml."""
    from deepksoc import filters

    return filters.build(name)


def eval_settings(**changes):
    """Closed-loop settings the evaluation tests share: the eKF, the paper's cost, plain
    Gaussians, no posterior yardstick."""
    from deepksoc import filters

    return {**dict(cost=paper_cost(), truncation=None, filter=filters.EKF(),
                   allow_filter_mismatch=False, posterior="none", particles=100,
                   divergence_bound=None), **changes}


def deep_module(state_dim=3, input_dim=1, *overrides):
    """A KoopmanModule built from conf/model/deep.yaml (``overrides``: 'model.KEY=VALUE')."""
    from deepksoc.config import instantiate
    from deepksoc.pipeline import compose

    cfg = compose("train", list(overrides))
    return instantiate(cfg.model, "model", state_dim=state_dim, input_dim=input_dim)


@pytest.fixture(scope="session")
def artefacts(tmp_path_factory):
    from artefacts import Artefacts

    return Artefacts(tmp_path_factory.mktemp("artefacts"))
