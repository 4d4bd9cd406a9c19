"""What the benchmark scripts time (scripts/bench_simulator.py, bench_evaluate.py,
bench_threads.py): each rate beside a baseline measured in the same run, never an absolute time
asserted anywhere."""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
import time
from datetime import datetime

import numpy as np
import torch

from deepksoc import config, filters, pf, policies, simulate, threads
from deepksoc.pipeline.problem import Problem
from deepksoc.simulate.noise import Noise, sample_noise

# (batch, horizon): horizons keep every row at a few million trajectory-steps.
SIZES = [(1, 2000), (100, 1000), (10_000, 200), (100_000, 100), (1_000_000, 20)]
QUICK = [(1, 500), (100, 200), (10_000, 50), (100_000, 20)]


def numpy_loop(system, x: np.ndarray, P: np.ndarray, us: np.ndarray) -> np.ndarray:
    """One eKF's CE information states on the paper's plant, stepped in a Python loop with
    numpy, η (its Cholesky factor) included: the way the authors' code and filterpy work.

    x (3,), P (3, 3) the predicted belief, us (T,) the inputs; returns η (T+1, 9), the same
    sequence :func:`deepksoc.simulate.rollout` computes for one trajectory."""
    A, Bm = system.A.numpy(), system.B.numpy()
    W, R = system.process_cov.numpy(), system.measurement_cov.numpy()
    # vech by columns, info_state's order
    eye, rows = np.eye(3), np.triu_indices(3)[::-1]
    etas = np.empty((len(us) + 1, 9))
    etas[0] = np.concatenate([x, np.linalg.cholesky(P)[rows]])
    for k, u in enumerate(us):
        s = x.sum() - system.threshold
        H = (1.0 if s > 0 else np.exp(s)) * np.ones((1, 3))
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T
        G = eye - K @ H
        P = G @ P @ G.T + K @ R @ K.T
        x = A @ x + Bm[:, 0] * u
        P = A @ P @ A.T + W
        etas[k + 1] = np.concatenate([x, np.linalg.cholesky(P)[rows]])
    return etas


def numpy_loop_rate(system, steps: int) -> float:
    """Trajectory-steps/s of :func:`numpy_loop` over ``steps`` steps."""
    rng = np.random.default_rng(0)
    x, P = rng.standard_normal(3), np.diag(rng.random(3))
    us = 0.2 * rng.standard_normal(steps)
    start = time.perf_counter()
    numpy_loop(system, x, P, us)
    return steps / (time.perf_counter() - start)


def best_of(fn, repeats: int) -> float:
    """The shortest of ``repeats`` timings of ``fn()`` (seconds)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def simulator_rates(system, filter_name: str, B: int, T: int, *, repeats: int,
                    targets_only: bool, eager: bool) -> dict[str, float | None]:
    """Trajectory-steps/s of the CE rollout (fused, into a reused buffer, eager) and of the
    closed loop (fused filter and plant, the policy called in Python; the policy fused too;
    each also with its noise drawn as the evaluation draws it, seed by seed) at B trajectories ×
    T steps, compilation done once before
    timing and reported apart (seconds, ``compile``)."""
    filt = filters.build(filter_name, system)
    g = torch.Generator().manual_seed(0)
    mean0, cov0, u = simulate.sample_ce_inputs(
        system, B, T, input_signal=simulate.GaussianInput(std=0.2, mean=0.0),
        initial_mean=simulate.GaussianMean(std=1.0, mean=0.0),
        initial_cov=simulate.DiagUniformCov(low=0.1, high=1.0), generator=g)
    K = torch.tensor([[0.1, 0.5, 0.2]], dtype=torch.float64)

    def policy(mean, cov):  # a plain function: the loop calls it every step
        return -(mean @ K.T)

    fused = policies.CELQR(K, config.build("cost/paper"))  # the same u, inside the fused step
    run = dict(filter=filt, compile=True)
    start = time.perf_counter()
    simulate.rollout(system, mean0, cov0, u[:, :1], **run)
    for p in (policy, fused):
        simulate.closed_loop(system, p, simulate.sample_noise(system, B, 1, g), **run)
    out = {"compile": time.perf_counter() - start}
    out["fused"] = B * T / best_of(lambda: simulate.rollout(system, mean0, cov0, u, **run), repeats)
    buf = torch.empty(T + 1, 9, B, dtype=torch.float64)
    out["reused"] = B * T / best_of(
        lambda: simulate.rollout(system, mean0, cov0, u, out=buf, **run), repeats + 1)
    out.update(dict.fromkeys(("eager", "closed_loop", "closed_loop_noise", "closed_loop_fused",
                              "closed_loop_fused_noise")))
    if targets_only:
        return out
    if eager:
        out["eager"] = B * T / best_of(lambda: simulate.rollout(system, mean0, cov0, u, filter=filt,
                                                                compile=False), 1)
    noise = simulate.sample_noise(system, B, T, g)
    out["closed_loop"] = B * T / best_of(lambda: simulate.closed_loop(system, policy, noise, **run),
                                         repeats)
    def seeds_noise():  # the evaluation's: each seed's own stream
        return simulate.seed_noise(system, range(B), T, truncation=None, x0="prior")

    # best of two at least: the first run compiles for the seeds' noise layout (its strides)
    out["closed_loop_noise"] = B * T / best_of(lambda: simulate.closed_loop(
        system, policy, seeds_noise(), **run), max(2, repeats))
    out["closed_loop_fused"] = B * T / best_of(
        lambda: simulate.closed_loop(system, fused, noise, **run), repeats)
    out["closed_loop_fused_noise"] = B * T / best_of(lambda: simulate.closed_loop(
        system, fused, seeds_noise(), **run), max(2, repeats))
    return out


def particle_filter_rates(system, seeds: int, particles: int, T: int, *,
                          repeats: int) -> dict[str, float]:
    """Particle-steps/s of the particle filter on ``seeds`` × ``particles`` along a closed loop
    of T steps (a linear policy under the eKF): the yardstick (:func:`deepksoc.pf.bootstrap`)
    eager and compiled, the filter feeding the policy (``filter=pf``) eager and compiled, and
    the filter's own noise draws alone (what bounds the rest); compilation apart (seconds)."""
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[0.1, 0.5, 0.2]], dtype=torch.float64)

    def policy(mean, cov):
        return -(mean @ K.T)

    run = simulate.closed_loop(system, policy, simulate.sample_noise(system, seeds, T, g))
    ids = range(seeds)
    work = seeds * particles * T

    def yardstick(compile, steps=T):
        pf.bootstrap(system, run.u[:, :steps], run.y[:, :steps], particles=particles,
                     seeds=ids, compile=compile)

    loop_noise = simulate.seed_noise(system, list(ids), T, truncation=None, x0="prior")

    def in_loop(compile, noise=loop_noise):
        simulate.closed_loop(system, policy, noise, filter=filters.PF(particles=particles),
                             compile=compile)

    def draws():
        belief = pf.ParticleFilter(system, particles=particles, seeds=ids, horizon=T,
                                   mean0=system.initial_mean.expand(seeds, system.state_dim),
                                   cov0=system.initial_cov.expand(seeds, *system.initial_cov.shape))
        for k in range(T):
            belief._draws.at(k)

    start = time.perf_counter()
    yardstick(True, 1)
    in_loop(True, simulate.seed_noise(system, list(ids), 1, truncation=None, x0="prior"))
    out = {"compile": time.perf_counter() - start}
    out["draws"] = work / best_of(draws, repeats)
    out["yardstick_eager"] = work / best_of(lambda: yardstick(False), 1)
    out["yardstick"] = work / best_of(lambda: yardstick(True), repeats)
    out["in_loop_eager"] = work / best_of(lambda: in_loop(False), 1)
    out["in_loop"] = work / best_of(lambda: in_loop(True), repeats)
    return out


# -- threads --------------------------------------------------------------------------------

_NEIGHBOUR = "import numpy as np\na = np.random.rand(1500, 1500)\nwhile True:\n    a @ a\n"


@contextlib.contextmanager
def neighbour(count: int = 2):
    """Another CPU-bound job beside the block: numpy matrix products on ``count`` threads in a
    subprocess (a shared machine's situation), stopped after it."""
    env = {**os.environ, **{k: str(count) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                     "MKL_NUM_THREADS")}}
    job = subprocess.Popen([sys.executable, "-c", _NEIGHBOUR], env=env)
    try:
        time.sleep(1.0)  # let it take the cores before timing starts
        yield job
    finally:
        job.kill()
        job.wait()


def seconds_on_threads(work, counts, *, repeats: int = 1) -> dict[int, float]:
    """{count: seconds}: the shortest of ``repeats`` runs of ``work(count)`` (which returns its
    own seconds, or None to be timed whole) with torch on each thread count, after one untimed
    run on that count (compilation, caches)."""
    out = {}
    for count in counts:
        with threads.using(count):
            work(count)
            best = float("inf")
            for _ in range(repeats):
                start = time.perf_counter()
                seconds = work(count)
                best = min(best, time.perf_counter() - start if seconds is None else seconds)
        out[count] = best
    return out


# -- the evaluation's -----------------------------------------------------------------------

def noise_seed_by_seed(system, seeds, horizon: int) -> Noise:
    """The evaluation's noise drawn as it was before issue 24 (the baseline of its row in
    docs/speed.md): each seed's by sample_noise, its factors computed again."""
    parts = [sample_noise(system, 1, horizon, torch.Generator().manual_seed(s)) for s in seeds]
    return Noise(x0=torch.cat([p.x0 for p in parts]), w=torch.cat([p.w for p in parts], 2),
                 v=torch.cat([p.v for p in parts], 2), v_standard=system.state_dependent_noise)


_STAMP = re.compile(r"^\[(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3})\]")


def cli_phases(cmd: list[str]) -> dict[str, float]:
    """``cmd`` (a ``python -m deepksoc.evaluate`` command) run once, its seconds split by its log:
    start-up (until the closed loops start), closed loops, writing (until "wrote"), wall."""
    start = time.time()
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    wall = time.time() - start
    stamps = [(datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp(), line)
              for line in (out.stdout + out.stderr).splitlines() if (m := _STAMP.match(line))]
    loops_end, line = next((t, line) for t, line in stamps if "closed loops done" in line)
    wrote = next(t for t, line in stamps if " - wrote " in line)
    loops = float(re.search(r"closed loops done in ([\d.]+) s", line)[1])
    return {"start-up": loops_end - loops - start, "closed loops": loops,
            "writing": wrote - loops_end, "wall": wall}


# -- the belief MPC's -----------------------------------------------------------------------

def mpc_problem(problem: str | None = None, filter: str = "ekf") -> tuple[Problem, str]:
    """The problem whose belief MPC is timed and its ``conf/policy`` option: a benchmark
    problem's ``mpc`` controller, or (None) the paper's system under ``conf/policy/mpc.yaml``."""
    if problem is None:
        return Problem.of("paper", filter=filter), "mpc"
    spec = Problem.spec_of(problem)
    return Problem.from_spec(spec, filter=filter), spec.policies.get("mpc", "mpc")


def mpc_prepare_seconds(seeds: int, settings: dict | None = None, problem: str | None = None,
                        filter: str = "ekf") -> float:
    """Seconds the compiled MPC of :func:`mpc_problem` (``settings`` set in its node) takes to
    prepare for ``seeds`` trajectories: in a fresh process, the compilation a later run pays
    (inductor's disk cache holds the kernels, the trace is paid again)."""
    problem, option = mpc_problem(problem, filter)
    mpc = problem.policy(option, settings={"compile": True, **(settings or {})})
    system = problem.system
    mpc.prepare(system.initial_mean.expand(seeds, -1), system.initial_cov.expand(seeds, -1, -1))
    return mpc.compile_seconds


def second_process(call: str) -> float:
    """The float a fresh Python process prints for ``call`` (an expression of this module)."""
    out = subprocess.run([sys.executable, "-c", "from deepksoc.pipeline import throughput; "
                          f"print(throughput.{call})"], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])
