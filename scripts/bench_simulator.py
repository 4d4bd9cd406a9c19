"""Throughput of the batched filter simulator on the paper's plant (float64), eKF and UKF.

Prints, per filter, trajectory-steps per second of
  * CE-mode rollouts including η (the dataset path), fused with torch.compile and eager,
  * measured-mode closed loop (plant + noise + filter on real y + a linear policy),
beside a per-trajectory numpy loop that steps one eKF at a time (the way the
authors' code and filterpy work), with the ratio. Compilation is done once per
batch size before timing and reported separately. ``--targets`` times only the issue's
target row (B = 10⁵, T = 20, end to end, fresh buffers) for both filters.

    python scripts/bench_simulator.py [--quick] [--repeats 3] [--filters ekf ukf] [--targets]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from deepksoc import simulate, systems

# (batch, horizon): horizons keep every row at a few million trajectory-steps.
SIZES = [(1, 2000), (100, 1000), (10_000, 200), (100_000, 100), (1_000_000, 20)]
QUICK = [(1, 500), (100, 200), (10_000, 50), (100_000, 20)]


def numpy_loop_rate(system, steps: int) -> float:
    """One filter stepped in a Python loop with numpy, η (Cholesky) included."""
    A = system.A.numpy()
    Bm = system.B.numpy()
    W = system.process_cov.numpy()
    R = system.measurement_cov.numpy()
    rng = np.random.default_rng(0)
    x = rng.standard_normal(3)
    P = np.diag(rng.random(3))
    us = 0.2 * rng.standard_normal(steps)
    eye = np.eye(3)
    start = time.perf_counter()
    for k in range(steps):
        s = x.sum() - system.threshold
        H = (1.0 if s > 0 else np.exp(s)) * np.ones((1, 3))
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T
        G = eye - K @ H
        P = G @ P @ G.T + K @ R @ K.T
        x = A @ x + Bm[:, 0] * us[k]
        P = A @ P @ A.T + W
        L = np.linalg.cholesky(P)
        _eta = np.concatenate([x, L[np.tril_indices(3)]])
    return steps / (time.perf_counter() - start)


def best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (no 10^6 row)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-eager", action="store_true", help="skip the eager columns")
    ap.add_argument("--sizes", nargs="*", default=None, metavar="BxT",
                    help="rows to run, e.g. 100000x100 (default: the full table)")
    ap.add_argument("--filters", nargs="+", default=["ekf", "ukf"])
    ap.add_argument("--targets", action="store_true",
                    help="only the CE rollout at B = 1e5, T = 20 (fresh buffers), per filter")
    args = ap.parse_args()
    torch.manual_seed(0)
    system = systems.make("paper")
    sizes = QUICK if args.quick else SIZES
    if args.sizes:
        sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes]
    ref = numpy_loop_rate(system, 5000)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, float64, paper system")
    print(f"per-trajectory numpy loop: {ref:.3g} trajectory-steps/s\n")
    if args.targets:
        sizes = [(100_000, 20)]
    header = ("| filter | batch | T | CE fused | × numpy loop | CE fused, reused buffer (out=) "
              "| × numpy loop | CE eager | closed loop fused | closed loop + noise draw | compile (s) |")
    print(header)
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    K = torch.tensor([[0.1, 0.5, 0.2]], dtype=torch.float64)

    def policy(mean, cov):
        return -(mean @ K.T)

    for filt, (B, T) in ((f, size) for f in args.filters for size in sizes):
        g = torch.Generator().manual_seed(0)
        mean0, cov0, u = simulate.sample_ce_inputs(
            system, B, T, input_signal=simulate.GaussianInput(std=0.2, mean=0.0),
            initial_mean=simulate.GaussianMean(std=1.0, mean=0.0),
            initial_cov=simulate.DiagUniformCov(low=0.1, high=1.0), generator=g,
        )
        run = dict(filter=filt, compile=True)
        start = time.perf_counter()
        simulate.rollout(system, mean0, cov0, u[:, :1], **run)
        noise1 = simulate.sample_noise(system, B, 1, g)
        simulate.closed_loop(system, policy, noise1, **run)
        compile_s = time.perf_counter() - start
        t_fused = best_of(lambda: simulate.rollout(system, mean0, cov0, u, **run), args.repeats)
        buf = torch.empty(T + 1, 9, B, dtype=torch.float64)
        t_reused = best_of(lambda: simulate.rollout(system, mean0, cov0, u, out=buf, **run),
                           args.repeats + 1)
        rate, rate_r = B * T / t_fused, B * T / t_reused
        if args.targets:
            print(f"| {filt} | {B:,} | {T} | {rate:.3g} | {rate / ref:,.0f}× | {rate_r:.3g} "
                  f"| {rate_r / ref:,.0f}× | – | – | – | {compile_s:.1f} |", flush=True)
            continue
        if args.no_eager or B * T > 2_000_000 and B == 1:
            eager = "–"
        else:
            t_eager = best_of(lambda: simulate.rollout(system, mean0, cov0, u, filter=filt,
                                                       compile=False), 1)
            eager = f"{B * T / t_eager:.3g}"
        noise = simulate.sample_noise(system, B, T, g)
        t_cl = best_of(lambda: simulate.closed_loop(system, policy, noise, **run), args.repeats)

        def with_noise():
            simulate.closed_loop(system, policy, simulate.sample_noise(system, B, T, g), **run)

        t_cln = best_of(with_noise, 1)
        print(f"| {filt} | {B:,} | {T} | {rate:.3g} | {rate / ref:,.0f}× | {rate_r:.3g} "
              f"| {rate_r / ref:,.0f}× | {eager} | {B * T / t_cl:.3g} "
              f"| {B * T / t_cln:.3g} | {compile_s:.1f} |", flush=True)


if __name__ == "__main__":
    main()
