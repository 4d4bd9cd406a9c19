"""The batched Riccati solves the scheduled read-outs make every step: the structured doubling
algorithm from nothing against Newton–Kleinman from the previous step's solution, per lifted
dimension, on one thread; the measurement behind ``deepksoc.design.batched.NEWTON_MAX_DIM`` (the
largest dimension at which :func:`~deepksoc.design.batched.solve` takes the warm start).

Each pair is a random A of spectral radius 0.95 and a random B (one input, Q = I, R = 1); the
warm start is the solution of the same pair with B moved by 1% (the previous step's belief).
Both solutions are checked against each other. A second table times the stability check of the
solutions' closed loops A − BK: their eigenvalues against the bound a power of the loop gives
(:func:`~deepksoc.design.batched.radius_bound`, what the solves use), with how many loops a power
certified and whether both decide stability alike.

    python scripts/bench_riccati.py [--dims 2 3 4 6 8 12] [--batch 1000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from deepksoc import threads
from deepksoc.design import batched


def seconds(call, repeats: int) -> float:
    """The median seconds of ``call()`` over ``repeats`` calls, after one untimed."""
    call()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def pairs(n: int, batch: int, seed: int = 0):
    """(A (batch, n, n), B, the moved B, Q, R): the pairs of one dimension (module docstring)."""
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(batch, n, n, generator=g, dtype=torch.float64)
    A = 0.95 * A / torch.linalg.eigvals(A).abs().amax(-1)[:, None, None]
    B = torch.randn(batch, n, 1, generator=g, dtype=torch.float64)
    return A, B, 1.01 * B, torch.eye(n, dtype=torch.float64), torch.eye(1, dtype=torch.float64)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dims", nargs="+", type=int, default=[2, 3, 4, 6, 8, 12],
                    help="lifted dimensions n (2 3 4 6 8 12)")
    ap.add_argument("--batch", type=int, default=1000, help="pairs batched (1000)")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls, median (3)")
    args = ap.parse_args()
    print(f"torch {torch.__version__}, one thread, {args.batch} pairs batched; "
          f"solve() warm-starts at n <= {batched.NEWTON_MAX_DIM}\n")
    print("| n | doubling from nothing (s) | Newton–Kleinman warm (s) | warm / doubling "
          "| solve() takes | max relative difference |")
    print("|---:|---:|---:|---:|---|---:|")
    loops = []
    with threads.using(1):
        for n in args.dims:
            A, B, moved, Q, R = pairs(n, args.batch)
            start, _ = batched.sda(A, B, Q, R)
            cold = seconds(lambda: batched.sda(A, moved, Q, R), args.repeats)
            warm = seconds(lambda: batched.newton_kleinman(A, moved, Q, R, start), args.repeats)
            P_cold, ok_cold = batched.sda(A, moved, Q, R)
            P_warm, ok_warm = batched.newton_kleinman(A, moved, Q, R, start)
            if not bool(ok_cold.all() and ok_warm.all()):
                raise SystemExit(f"bench_riccati: n = {n}: a solve did not converge "
                                 f"(doubling {int((~ok_cold).sum())}, Newton "
                                 f"{int((~ok_warm).sum())} of {args.batch} pairs)")
            diff = float(((P_warm - P_cold).abs().amax((-1, -2))
                          / P_cold.abs().amax((-1, -2))).max())
            path = "Newton–Kleinman" if n <= batched.NEWTON_MAX_DIM else "doubling"
            print(f"| {n} | {cold:.4f} | {warm:.4f} | {warm / cold:.2f} | {path} | {diff:.1e} |",
                  flush=True)
            loops.append(A - moved @ batched.gain(A, moved, R, P_cold))
        print("\n| n | eigenvalues (s) | power bound (s) | bound / eigenvalues | certified by a power "
              "| same decisions |")
        print("|---:|---:|---:|---:|---:|---|")
        for n, M in zip(args.dims, loops):
            exact = seconds(lambda: batched.spectral_radius(M), args.repeats)
            bound = seconds(lambda: batched.radius_bound(M), args.repeats)
            radius, certified = batched.spectral_radius(M), batched.radius_bound(M)
            same = bool(torch.equal(radius < batched.MAX_RADIUS, certified < batched.MAX_RADIUS))
            print(f"| {n} | {exact:.4f} | {bound:.4f} | {bound / exact:.2f} "
                  f"| {int((certified != radius).sum())} of {len(M)} | {same} |", flush=True)


if __name__ == "__main__":
    main()
